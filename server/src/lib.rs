pub use spectravol_shared as shared;
pub mod gpu;
