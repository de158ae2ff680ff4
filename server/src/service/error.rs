//! The service's errors, as domain types: what went wrong behind the HTTP layer, without status codes.
//! `api::error` maps them to the API's JSON errors.

use crate::service::backend::RenderFailure;
use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum ServiceError {
    /// No dataset with this id (or it was deleted while the job waited).
    DatasetNotFound(String),
    /// The render queue holds `depth` jobs already.
    QueueFull { depth: usize },
    /// The render worker thread has stopped.
    WorkerStopped,
    /// The request's deadline passed, or its client went away, before the frame was done.
    Timeout,
    /// The requested renderer is not available on this server.
    RendererUnavailable,
    /// The backend failed; its kind says how.
    Render(RenderFailure),
    /// A bug.
    Internal(String),
}

impl fmt::Display for ServiceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ServiceError::DatasetNotFound(id) => write!(f, "no dataset `{id}`"),
            ServiceError::QueueFull { depth } => write!(f, "render queue is full ({depth} waiting); retry shortly"),
            ServiceError::WorkerStopped => write!(f, "the render worker has stopped"),
            ServiceError::Timeout => write!(f, "the render did not finish within the request timeout"),
            ServiceError::RendererUnavailable => write!(f, "the requested renderer is not available"),
            ServiceError::Render(failure) => write!(f, "{}", failure.message),
            ServiceError::Internal(m) => write!(f, "{m}"),
        }
    }
}

impl std::error::Error for ServiceError {}
