//! Rows of `f32` kept in an unnamed temporary file instead of memory: what a stage derives
//! per training image (cached activations, per-pixel targets) grows with the dataset, and is
//! read back a few rows at a time, so it lives on disk (in the operating system's page cache
//! while there is room) and the process's resident memory stays the same at any dataset size.
//!
//! The file is created in [`std::env::temp_dir`] (`TMPDIR`) and removed by the operating system
//! when the store is dropped or the process ends, killed or not.

use std::fs::File;
use std::io;

/// Rows of `width` values, appended in order and read back by index.
#[derive(Debug)]
pub struct RowFile {
    file: File,
    width: usize,
    len: usize,
}

/// Bytes of one value.
const F32: usize = std::mem::size_of::<f32>();

impl RowFile {
    /// An empty store of rows of `width` values.
    pub fn new(width: usize) -> io::Result<Self> {
        Ok(RowFile {
            file: tempfile::tempfile()?,
            width,
            len: 0,
        })
    }

    /// Values per row.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no row is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Appends whole rows (`values.len()` a multiple of the width).
    pub fn extend(&mut self, values: &[f32]) -> io::Result<()> {
        if self.width == 0 || !values.len().is_multiple_of(self.width) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "{} values are not whole rows of {}",
                    values.len(),
                    self.width
                ),
            ));
        }
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        write_at(&self.file, &bytes, (self.len * self.width * F32) as u64)?;
        self.len += values.len() / self.width;
        Ok(())
    }

    /// Rows `start..start + out.len() / width` into `out`.
    pub fn read_into(&self, start: usize, out: &mut [f32]) -> io::Result<()> {
        let rows = out.len() / self.width.max(1);
        if !out.len().is_multiple_of(self.width.max(1)) || start + rows > self.len {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "rows {start}..{} of {} (width {})",
                    start + rows,
                    self.len,
                    self.width
                ),
            ));
        }
        let mut bytes = vec![0u8; out.len() * F32];
        read_at(&self.file, &mut bytes, (start * self.width * F32) as u64)?;
        for (o, b) in out.iter_mut().zip(bytes.chunks_exact(F32)) {
            *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        Ok(())
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> io::Result<Vec<f32>> {
        let mut out = vec![0f32; self.width];
        self.read_into(i, &mut out)?;
        Ok(out)
    }

    /// Rows `idx`, in that order, one after another.
    pub fn gather(&self, idx: &[usize]) -> io::Result<Vec<f32>> {
        let mut out = vec![0f32; idx.len() * self.width];
        for (&i, o) in idx.iter().zip(out.chunks_exact_mut(self.width.max(1))) {
            self.read_into(i, o)?;
        }
        Ok(out)
    }

    /// Calls `f` with consecutive blocks of at most `rows` rows (and the first row's index),
    /// in order: a scan that holds one block at a time.
    pub fn for_each_block(&self, rows: usize, mut f: impl FnMut(usize, &[f32])) -> io::Result<()> {
        let rows = rows.max(1);
        let mut buf = Vec::new();
        for start in (0..self.len).step_by(rows) {
            let n = rows.min(self.len - start);
            buf.resize(n * self.width, 0.0);
            self.read_into(start, &mut buf)?;
            f(start, &buf);
        }
        Ok(())
    }
}

#[cfg(unix)]
fn write_at(file: &File, bytes: &[u8], offset: u64) -> io::Result<()> {
    std::os::unix::fs::FileExt::write_all_at(file, bytes, offset)
}

#[cfg(unix)]
fn read_at(file: &File, bytes: &mut [u8], offset: u64) -> io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, bytes, offset)
}

#[cfg(windows)]
fn write_at(file: &File, mut bytes: &[u8], mut offset: u64) -> io::Result<()> {
    while !bytes.is_empty() {
        let n = std::os::windows::fs::FileExt::seek_write(file, bytes, offset)?;
        bytes = &bytes[n..];
        offset += n as u64;
    }
    Ok(())
}

#[cfg(windows)]
fn read_at(file: &File, mut bytes: &mut [u8], mut offset: u64) -> io::Result<()> {
    while !bytes.is_empty() {
        let n = std::os::windows::fs::FileExt::seek_read(file, bytes, offset)?;
        if n == 0 {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
        bytes = &mut bytes[n..];
        offset += n as u64;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Whatever is appended in whatever pieces reads back as the same values, by row, by
        /// gathered indices and by blocks.
        #[test]
        fn rows_read_back_as_written(
            width in 1usize..7,
            pieces in proptest::collection::vec(proptest::collection::vec(any::<f32>(), 0..5), 0..6),
            picks in proptest::collection::vec(any::<prop::sample::Index>(), 0..10),
            block in 1usize..5,
        ) {
            let mut store = RowFile::new(width).unwrap();
            let mut all: Vec<f32> = Vec::new();
            for p in &pieces {
                let rows: Vec<f32> = p.iter().copied().cycle().take(p.len() * width).collect();
                store.extend(&rows).unwrap();
                all.extend(&rows);
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(store.len(), all.len() / width);
            if !all.is_empty() {
                let idx: Vec<usize> = picks.iter().map(|i| i.index(store.len())).collect();
                let want: Vec<f32> = idx.iter().flat_map(|&i| all[i * width..(i + 1) * width].to_vec()).collect();
                prop_assert_eq!(bits(&store.gather(&idx).unwrap()), bits(&want));
                prop_assert_eq!(bits(&store.row(store.len() - 1).unwrap()), bits(&all[all.len() - width..]));
            }
            let mut scanned = Vec::new();
            let mut next = 0;
            store.for_each_block(block, |start, rows| {
                assert_eq!(start, next);
                next += rows.len() / width;
                scanned.extend_from_slice(rows);
            }).unwrap();
            prop_assert_eq!(bits(&scanned), bits(&all));
        }
    }

    #[test]
    fn partial_rows_and_rows_past_the_end_are_errors() {
        let mut store = RowFile::new(3).unwrap();
        assert!(store.extend(&[1.0, 2.0]).is_err());
        store.extend(&[1.0, 2.0, 3.0]).unwrap();
        assert!(store.row(1).is_err());
        assert!(store.gather(&[0, 1]).is_err());
        assert_eq!(store.row(0).unwrap(), vec![1.0, 2.0, 3.0]);
    }
}
