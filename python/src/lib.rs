//! The native part of the `parasdm` Python package (`parasdm._native`): the model files of
//! the `parasdm/1` format ([`model`]) and tabular MDPs given as arrays ([`mdp`]). Every solve
//! runs with the GIL released. The Python layer (`python/parasdm/`) turns the arguments of
//! the public API into these calls and the JSON reports into result objects.

use pyo3::prelude::*;

mod errors;
mod mdp;
mod model;

/// The module `parasdm._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<model::Model>()?;
    m.add_class::<mdp::ArrayMdp>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
