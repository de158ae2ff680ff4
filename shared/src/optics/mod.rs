//! Optical models: the Kubelka-Munk two-flux layer model, the precomputed R/T tables built from it, and
//! refraction at index-of-refraction interfaces.

pub mod km;
pub mod km_segments;
pub mod km_table;
pub mod refraction;
