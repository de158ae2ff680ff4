pub use spectravol_shared as shared;
