//! Optical models: refraction at index-of-refraction interfaces.
pub mod refraction;
