//! SEMPose geometry core: everything that must be exact and fast on the CPU.
//!
//! Pure Rust (no Python); the `sempose-py` crate binds it as `sempose._geom`.
//! Conventions ("Conventions" in docs/design.md): millimetres, `x_cam = R x_model + t`, row-major
//! buffers, 6D = first two columns of R.

// `!(x > eps)` is deliberate throughout: unlike `x <= eps` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod collision;
pub mod error;
pub mod labels;
pub mod metrics;
pub mod render;
pub mod rotation;
pub mod translation;
pub mod visibility;

pub use error::{GeomError, Result};
