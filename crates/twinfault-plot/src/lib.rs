//! Figures of twinfault, drawn with plotters: [`plot_results`] redraws every figure of a
//! results folder from its saved files (nothing is recomputed), [`plot_dataset`] draws one
//! figure per label of a dataset.
//!
//! Every figure is written three times from one drawing code, generic over the plotters
//! backend: `NAME.png` (300 dpi), `NAME.svg` and `NAME.pdf` (the SVG converted by svg2pdf,
//! text kept as text). A figure is 1050 px wide, a 3.5 in column at 300 dpi (the onset figure
//! two columns), with no text under 7 pt at that size. Text uses DejaVu Sans, embedded in the
//! crate (`assets/`, see its licence file there) for the PNG and the PDF alike, so no system
//! font libraries are needed. Every file is written atomically: drawn into a temporary file in
//! the target folder and renamed into place once all three formats are complete.
#![warn(missing_docs)]

mod dataset;
mod draw;
mod error;
mod figures;
mod names;
mod render;
mod results;
mod timeseries;

pub use dataset::plot_dataset;
pub use error::PlotError;
pub use results::{plot_fidelity, plot_observer_traces, plot_results};
