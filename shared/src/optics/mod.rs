//! Optical models: the Kubelka-Munk two-flux layer model and the precomputed R/T tables built from it.

pub mod km;
pub mod km_table;
