//! One module per kind of figure.

pub(crate) mod accuracy;
pub(crate) mod confusion;
pub(crate) mod onset;
pub(crate) mod residuals;
pub(crate) mod sag;
pub(crate) mod series;
pub(crate) mod sweep;
pub(crate) mod timing;
