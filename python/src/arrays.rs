//! numpy in and out: any array-like becomes a `float64` view (ints and strided arrays are
//! converted by `numpy.asarray`, without a copy when the array already is `float64`), and a
//! wrong shape or a non-finite entry is a `ValueError` that names the parameter.

use nalgebra::SMatrix;
use numpy::ndarray::Dimension;
use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

/// `numpy.asarray(obj, dtype=float64)`, refused with the parameter's name when it is not numeric.
pub fn f64_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    let py = obj.py();
    if let Ok(array) = obj.cast::<PyArrayDyn<f64>>() {
        return Ok(array.readonly());
    }
    let numpy = py.import("numpy")?;
    let converted = numpy
        .call_method1("asarray", (obj, numpy.getattr("float64")?))
        .map_err(|e| {
            PyTypeError::new_err(format!(
                "`{name}`: expected an array of numbers, got {}: {e}",
                type_name(obj)
            ))
        })?;
    Ok(converted.cast::<PyArrayDyn<f64>>()?.readonly())
}

/// The type name of `obj`, for messages.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// Refuses `array` unless its shape is `expected` (`None` = any length on that axis).
pub fn check_shape(
    array: &PyReadonlyArrayDyn<'_, f64>,
    expected: &[Option<usize>],
    name: &str,
) -> PyResult<()> {
    let shape = array.shape();
    let fits = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(&s, e)| e.is_none_or(|e| e == s));
    if fits {
        return Ok(());
    }
    let want: Vec<String> = expected
        .iter()
        .map(|e| e.map_or("N".to_string(), |e| e.to_string()))
        .collect();
    Err(PyValueError::new_err(format!(
        "`{name}`: expected shape ({}), got {:?}",
        want.join(", "),
        shape
    )))
}

/// Refuses a NaN or infinite entry, naming its index.
pub fn check_finite(array: &PyReadonlyArrayDyn<'_, f64>, name: &str) -> PyResult<()> {
    let view = array.as_array();
    match view.indexed_iter().find(|(_, v)| !v.is_finite()) {
        None => Ok(()),
        Some((index, v)) => Err(PyValueError::new_err(format!(
            "`{name}`: entry {:?} is {v}, not a finite number",
            index.slice()
        ))),
    }
}

/// A finite `R × C` matrix (a vector when `C = 1`, which also accepts shape `(R,)`).
pub fn matrix<const R: usize, const C: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<SMatrix<f64, R, C>> {
    let array = f64_array(obj, name)?;
    if C == 1 && array.ndim() == 1 {
        check_shape(&array, &[Some(R)], name)?;
    } else {
        check_shape(&array, &[Some(R), Some(C)], name)?;
    }
    check_finite(&array, name)?;
    let view = array.as_array();
    let flat: Vec<f64> = view.iter().copied().collect();
    // `flat` is row-major.
    Ok(SMatrix::<f64, R, C>::from_row_slice(&flat))
}

/// `N` matrices of `R × C` (or vectors of `R` when `C` is `None`) from an `(N, R, C)` array,
/// or one `(R, C)` matrix for all `N` when `shareable`; held row-major and contiguous (a
/// strided array is copied once).
pub struct Stack {
    data: Vec<f64>,
    shared: bool,
}

impl Stack {
    /// Checks the shape and that every entry is finite.
    pub fn new(
        obj: &Bound<'_, PyAny>,
        n: usize,
        rows: usize,
        cols: Option<usize>,
        shareable: bool,
        name: &str,
    ) -> PyResult<Self> {
        let array = f64_array(obj, name)?;
        let per_row: Vec<Option<usize>> =
            std::iter::once(Some(rows)).chain(cols.map(Some)).collect();
        let shared = shareable && array.ndim() == per_row.len();
        if shared {
            check_shape(&array, &per_row, name)?;
        } else {
            let all: Vec<Option<usize>> = std::iter::once(Some(n)).chain(per_row).collect();
            check_shape(&array, &all, name)?;
        }
        // `as_slice` also accepts a Fortran-ordered array (a transpose, `asfortranarray`),
        // whose memory is not in row order: only a C-ordered one is copied as it lies.
        let data = match array.as_slice() {
            Ok(contiguous) if array.is_c_contiguous() => contiguous.to_vec(),
            _ => array.as_array().iter().copied().collect(),
        };
        if let Some(k) = data.iter().position(|v| !v.is_finite()) {
            let width = rows * cols.unwrap_or(1);
            let index = if shared {
                format!("{k}")
            } else {
                format!("row {}, entry {}", k / width, k % width)
            };
            return Err(PyValueError::new_err(format!(
                "`{name}`: {index} is {}, not a finite number",
                data[k]
            )));
        }
        Ok(Self { data, shared })
    }

    /// The `R × C` matrix of row `i` (the shared one when there is one).
    pub fn row<const R: usize, const C: usize>(&self, i: usize) -> SMatrix<f64, R, C> {
        let start = if self.shared { 0 } else { i * R * C };
        SMatrix::<f64, R, C>::from_row_slice(&self.data[start..start + R * C])
    }
}

/// Keys from an integer sequence or array (`uint64`, or non-negative Python ints).
pub fn keys(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<u64>> {
    let py = obj.py();
    let numpy = py.import("numpy")?;
    let array = numpy.call_method1("asarray", (obj,))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    if kind != "i" && kind != "u" {
        return Err(PyTypeError::new_err(format!(
            "`{name}`: expected integer keys, got dtype {}",
            array.getattr("dtype")?.str()?
        )));
    }
    if kind == "i"
        && array
            .call_method0("min")
            .ok()
            .is_some_and(|m| m.extract::<i64>().is_ok_and(|m| m < 0))
    {
        return Err(PyValueError::new_err(format!(
            "`{name}`: a key is negative"
        )));
    }
    if array.getattr("ndim")?.extract::<usize>()? != 1 {
        return Err(PyValueError::new_err(format!(
            "`{name}`: expected a 1-D sequence of keys"
        )));
    }
    let as_u64 = array.call_method1("astype", (numpy.getattr("uint64")?,))?;
    let as_u64 = as_u64.cast::<PyArrayDyn<u64>>()?.readonly();
    Ok(as_u64.as_array().iter().copied().collect())
}

/// A finite square matrix of any size: `(D, column-major entries)`.
pub fn square(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(usize, Vec<f64>)> {
    let array = f64_array(obj, name)?;
    let d = array.shape().first().copied().unwrap_or(0);
    check_shape(&array, &[Some(d), Some(d)], name)?;
    if d == 0 {
        return Err(PyValueError::new_err(format!("`{name}`: empty")));
    }
    check_finite(&array, name)?;
    let view = array.as_array();
    Ok((d, (0..d * d).map(|k| view[&[k % d, k / d][..]]).collect()))
}
