//! `sempose._geom`: thin PyO3 binding of the `sempose-geom` core.
//!
//! Every function checks shape, dtype, contiguity and finiteness of its arrays at
//! the boundary ([`convert`]), releases the GIL around the Rust work and maps
//! [`sempose_geom::GeomError`] to `InvalidInputError` (a `ValueError` subclass).
//! Nothing here panics on user data.

// Argument names follow the Python API and the paper (R, K, t).
#![allow(non_snake_case)]

use pyo3::prelude::*;

pub mod convert;
mod py_collision;
mod py_geometry;
mod py_metrics;
mod py_render;
#[cfg(feature = "testing")]
mod py_testing;
mod py_visibility;

pub use convert::InvalidInputError;

#[pymodule]
#[pyo3(name = "_geom")]
fn sempose_geom_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("InvalidInputError", m.py().get_type::<InvalidInputError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    py_collision::register(m)?;
    py_geometry::register(m)?;
    py_metrics::register(m)?;
    py_render::register(m)?;
    py_visibility::register(m)?;
    #[cfg(feature = "testing")]
    py_testing::register(m)?;
    Ok(())
}
