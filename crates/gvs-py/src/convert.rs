//! NumPy in, NumPy out: argument extraction with shape checks, and zero-copy outputs.
//!
//! Inputs are copied into owned `Vec<f64>` while the GIL is held (they are small: θ, knots,
//! configurations), so no Python-owned memory is read while the GIL is released. Outputs are
//! moved into NumPy without a copy: the `Vec` becomes the array's buffer.

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

use crate::error::{invalid_value, shape_error, GvsError};

/// One expected dimension of an array argument.
#[derive(Debug, Clone, Copy)]
pub enum Dim {
    /// Any size (at least `min`), shown as the given symbol, e.g. `B`.
    Any(&'static str, usize),
    /// Exactly this size.
    Is(usize),
    /// Exactly this size, shown as a symbol whose value is explained, e.g. `K` = len(knot_times).
    Named(&'static str, usize),
}

/// A float64 array argument, copied out of NumPy in row-major order.
#[derive(Debug)]
pub struct ArrayArg {
    /// The argument's name, used in every message.
    pub name: &'static str,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its values, row-major.
    pub data: Vec<f64>,
}

fn fmt_shape(shape: &[usize]) -> String {
    match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!("({})", shape.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

fn fmt_pattern(pattern: &[Dim]) -> String {
    let parts: Vec<String> = pattern
        .iter()
        .map(|d| match d {
            Dim::Any(s, _) | Dim::Named(s, _) => s.to_string(),
            Dim::Is(n) => n.to_string(),
        })
        .collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

fn fmt_conditions(pattern: &[Dim]) -> String {
    let mut c = Vec::new();
    for d in pattern {
        match d {
            Dim::Any(s, min) if *min > 0 => c.push(format!("{s} >= {min}")),
            Dim::Named(s, n) => c.push(format!("{s} = {n}")),
            _ => {}
        }
    }
    if c.is_empty() {
        String::new()
    } else {
        format!(" with {}", c.join(", "))
    }
}

impl ArrayArg {
    /// Extracts `obj` as a float64 NumPy array of any layout.
    pub fn extract(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<Self> {
        let arr = obj.cast::<PyArrayDyn<f64>>().map_err(|_| {
            let got = match obj.getattr("dtype") {
                Ok(dt) => format!("{} with dtype {}", obj.get_type().name().map(|n| n.to_string()).unwrap_or_default(), dt),
                Err(_) => obj.get_type().name().map(|n| n.to_string()).unwrap_or_default(),
            };
            PyTypeError::new_err(format!("{name}: expected a numpy.ndarray of dtype float64, got {got}"))
        })?;
        let ro = arr.try_readonly().map_err(|e| GvsError::new_err(format!("{name}: cannot borrow the array: {e}")))?;
        let shape = ro.shape().to_vec();
        let data = match ro.as_slice() {
            Ok(s) => s.to_vec(),
            Err(_) => ro.as_array().iter().copied().collect(),
        };
        Ok(ArrayArg { name, shape, data })
    }

    /// Extracts an optional argument (`None` → `None`).
    pub fn extract_opt(obj: Option<&Bound<'_, PyAny>>, name: &'static str) -> PyResult<Option<Self>> {
        match obj {
            None => Ok(None),
            Some(o) if o.is_none() => Ok(None),
            Some(o) => Self::extract(o, name).map(Some),
        }
    }

    /// Checks the shape against `pattern`; returns the sizes.
    pub fn expect(&self, py: Python<'_>, pattern: &[Dim]) -> PyResult<Vec<usize>> {
        let ok = self.shape.len() == pattern.len()
            && self.shape.iter().zip(pattern).all(|(&s, d)| match d {
                Dim::Any(_, min) => s >= *min,
                Dim::Is(n) | Dim::Named(_, n) => s == *n,
            });
        if ok {
            Ok(self.shape.clone())
        } else {
            Err(shape_error(
                py,
                format!(
                    "{}: expected shape {}{}, got {}",
                    self.name,
                    fmt_pattern(pattern),
                    fmt_conditions(pattern),
                    fmt_shape(&self.shape)
                ),
            ))
        }
    }

    /// Checks that every value is finite; names the first offender by its multi-index.
    pub fn expect_finite(&self, py: Python<'_>) -> PyResult<()> {
        if let Some(i) = self.data.iter().position(|v| !v.is_finite()) {
            let mut idx = vec![0usize; self.shape.len()];
            let mut rest = i;
            for (k, &s) in self.shape.iter().enumerate().rev() {
                if s > 0 {
                    idx[k] = rest % s;
                    rest /= s;
                }
            }
            let idx = idx.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", ");
            return Err(invalid_value(
                py,
                format!("{}: expected finite values, got {} at index [{}]", self.name, self.data[i], idx),
            ));
        }
        Ok(())
    }
}

/// Checks an optional positive thread count.
pub fn check_threads(py: Python<'_>, threads: Option<usize>) -> PyResult<Option<usize>> {
    match threads {
        Some(0) => Err(invalid_value(py, "threads: expected None or an integer >= 1, got 0")),
        t => Ok(t),
    }
}

/// A float64 NumPy array of any shape, as the bindings return them.
pub type Arr<'py> = Bound<'py, PyArrayDyn<f64>>;

/// Moves `data` into a NumPy array of `shape` (no copy). A size mismatch is a bug in gvs-core.
pub fn to_numpy<'py>(py: Python<'py>, what: &str, data: Vec<f64>, shape: &[usize]) -> PyResult<Arr<'py>> {
    let n = data.len();
    let arr = ArrayD::from_shape_vec(IxDyn(shape), data).map_err(|_| {
        GvsError::new_err(format!(
            "internal error in gvs-core: {what} has {n} values, expected shape {} (please report this bug)",
            fmt_shape(shape)
        ))
    })?;
    Ok(arr.into_pyarray(py))
}
