//! The lab: what we measure microwalk with, behind the `lab` feature (on by default in this
//! repository, off for a renderer that depends on the crate). The [`oracle`] (Embree's displaced
//! subdivision), the [`bench`](mod@bench) and [`compare`] harnesses and their [`metrics`], the [`stress`]
//! suite, built-in [`scenes`], [`render`] and [`plot`], and [`progress`] on long runs.

pub mod bench;
pub mod compare;
pub mod grid_prim;
pub mod heap;
pub mod metrics;
pub mod oracle;
pub mod plot;
pub mod progress;
pub mod rays;
pub mod render;
pub mod scan;
pub mod scenes;
pub mod stress;
