//! NumPy `.npy` feature matrices: `[N, D]` (or a single `[D]`/`[1, D]` row) of float32.
//!
//! float64 files are accepted and narrowed to f32 (numpy's default dtype is float64, and
//! losing precision below f32's is harmless for cosine scores); any other dtype is an error.

use crate::FormatError;
use npyz::{DType, NpyFile, Order, WriterBuilder};
use std::path::Path;

/// A row-major `[rows, cols]` f32 matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// `rows * cols` values, row-major.
    pub data: Vec<f32>,
}

impl Matrix {
    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
}

/// Reads an `.npy` file as a matrix. A 1-D array of length D is one row.
pub fn read_npy_matrix(path: &Path) -> Result<Matrix, FormatError> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    check_header(&bytes)
        .map_err(|m| FormatError::file(path, format!("not a valid .npy file: {m}")))?;
    let npy = NpyFile::new(&bytes[..])
        .map_err(|e| FormatError::file(path, format!("not a valid .npy file: {e}")))?;
    let shape: Vec<usize> = npy.shape().iter().map(|&s| s as usize).collect();
    let (rows, cols) = match shape.as_slice() {
        [d] => (1, *d),
        [n, d] => (*n, *d),
        _ => {
            return Err(FormatError::file(
                path,
                format!("expected a 2-D [N, D] (or 1-D [D]) array, found shape {shape:?}"),
            ))
        }
    };
    if cols == 0 {
        return Err(FormatError::file(
            path,
            format!("feature dimension is 0 (shape {shape:?})"),
        ));
    }
    let fortran = npy.order() == Order::Fortran;
    let dtype = match npy.dtype() {
        DType::Plain(t) => t.to_string(),
        other => {
            return Err(FormatError::file(
                path,
                format!("expected dtype float32, found {other:?}"),
            ))
        }
    };
    // The shape is the header's claim: checked against the bytes there are before any is read.
    let item = if dtype.ends_with('8') { 8 } else { 4 };
    let needed = rows.checked_mul(cols).and_then(|n| n.checked_mul(item));
    if needed.is_none_or(|n| n > bytes.len()) {
        return Err(FormatError::file(
            path,
            format!(
                "shape {shape:?} needs more data than the file's {} bytes",
                bytes.len()
            ),
        ));
    }
    let data: Vec<f32> = match dtype.as_str() {
        "<f4" | ">f4" => npy
            .into_vec::<f32>()
            .map_err(|e| FormatError::file(path, e.to_string()))?,
        "<f8" | ">f8" => npy
            .into_vec::<f64>()
            .map_err(|e| FormatError::file(path, e.to_string()))?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        other => {
            return Err(FormatError::file(
                path,
                format!("expected dtype float32 ('<f4'), found '{other}'"),
            ))
        }
    };
    if data.len() != rows * cols {
        return Err(FormatError::file(
            path,
            format!("shape {shape:?} but {} values", data.len()),
        ));
    }
    let data = if fortran && rows > 1 {
        let mut c = vec![0.0; data.len()];
        for r in 0..rows {
            for k in 0..cols {
                c[r * cols + k] = data[k * rows + r];
            }
        }
        c
    } else {
        data
    };
    Ok(Matrix { rows, cols, data })
}

/// The header of a plain array is one dict with one shape tuple. Anything nested is refused
/// before npyz parses it: its parser backtracks exponentially on nested brackets (fuzzing found
/// a 176-byte file that kept it busy for minutes).
fn check_header(bytes: &[u8]) -> Result<(), String> {
    if bytes.len() < 10 || !bytes.starts_with(b"\x93NUMPY") {
        return Err("no `\\x93NUMPY` magic".into());
    }
    let (start, len): (usize, usize) = match bytes[6] {
        1 => (10, u16::from_le_bytes([bytes[8], bytes[9]]) as usize),
        2 | 3 if bytes.len() >= 12 => (
            12,
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
        ),
        v => return Err(format!("format version {v} is not 1, 2 or 3")),
    };
    let header = bytes
        .get(start..start.saturating_add(len))
        .ok_or("the header is longer than the file")?;
    let count = |c: u8| header.iter().filter(|&&b| b == c).count();
    if count(b'{') > 1 || count(b'(') > 1 || count(b'[') > 0 {
        return Err(
            "the header is not one dict with one shape (a structured or nested dtype?)".into(),
        );
    }
    Ok(())
}

/// Writes a `[rows, cols]` float32 `.npy` file atomically.
pub fn write_npy_matrix(path: &Path, m: &Matrix) -> Result<(), FormatError> {
    crate::atomic::write_atomically(path, |w| {
        let mut writer = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&[m.rows as u64, m.cols as u64])
            .writer(w)
            .begin_nd()?;
        writer.extend(m.data.iter().copied())?;
        writer.finish()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_shapes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.npy");
        let m = Matrix {
            rows: 3,
            cols: 2,
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        };
        write_npy_matrix(&p, &m).unwrap();
        assert_eq!(read_npy_matrix(&p).unwrap(), m);
        assert_eq!(read_npy_matrix(&p).unwrap().row(1), &[3.0, 4.0]);

        let bad = dir.path().join("i.npy");
        let mut buf = Vec::new();
        {
            let mut w = npyz::WriteOptions::new()
                .default_dtype()
                .shape(&[2])
                .writer(&mut buf)
                .begin_nd()
                .unwrap();
            w.extend([1i32, 2]).unwrap();
            w.finish().unwrap();
        }
        std::fs::write(&bad, &buf).unwrap();
        let e = read_npy_matrix(&bad).unwrap_err().to_string();
        assert!(
            e.contains("expected dtype float32 ('<f4'), found '<i4'"),
            "{e}"
        );

        std::fs::write(&bad, b"not numpy").unwrap();
        assert!(read_npy_matrix(&bad)
            .unwrap_err()
            .to_string()
            .contains("not a valid .npy file"));
    }
}
