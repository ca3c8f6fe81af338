pub mod saved;
pub mod synthetic;
