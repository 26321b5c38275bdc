//! Spatial retrieval: every database position within a radius of a query position.
//!
//! [`GridIndex`] buckets positions into a uniform grid of cubic cells stored in CSR form (cell
//! offsets into one array of entry ids, with the positions copied in the same order), so a query
//! reads a few contiguous runs and allocates nothing. [`BruteForce`] scans every position; it is
//! the reference the grid is tested and benchmarked against. The boundary is inclusive:
//! an entry at exactly the radius is retrieved, as the paper's "within d_th" says.

/// Positions to search, as `[x, y, z]` in metres.
pub trait RadiusSearch {
    /// Appends to `out` the ids of all positions `p` with `|p − centre| ≤ radius`, in no
    /// particular order. `out` is not cleared, so a caller can reuse one buffer.
    fn within(&self, centre: [f64; 3], radius: f64, out: &mut Vec<u32>);
}

#[inline]
fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// Exhaustive scan; the reference implementation.
#[derive(Debug, Clone)]
pub struct BruteForce {
    positions: Vec<[f64; 3]>,
}

impl BruteForce {
    /// Indexes `positions` (ids are their indices).
    pub fn new(positions: &[[f64; 3]]) -> Self {
        Self {
            positions: positions.to_vec(),
        }
    }
}

impl RadiusSearch for BruteForce {
    fn within(&self, centre: [f64; 3], radius: f64, out: &mut Vec<u32>) {
        let r2 = radius * radius;
        for (i, p) in self.positions.iter().enumerate() {
            if dist2(*p, centre) <= r2 {
                out.push(i as u32);
            }
        }
    }
}

/// A uniform grid over the positions' bounding box, in compressed sparse row layout.
#[derive(Debug, Clone)]
pub struct GridIndex {
    origin: [f64; 3],
    cell: f64,
    dims: [usize; 3],
    /// `offsets[c]..offsets[c + 1]` is cell `c`'s run in `ids`/`sorted`.
    offsets: Vec<u32>,
    ids: Vec<u32>,
    sorted: Vec<[f64; 3]>,
}

/// Upper bound on the number of grid cells; above it the cell grows so memory stays small
/// even for a tiny cell over a large outdoor scene.
const MAX_CELLS: usize = 1 << 22;

impl GridIndex {
    /// Builds a grid with cells of side `cell` metres (best: the retrieval radius d_th).
    ///
    /// # Panics
    /// If `cell` is not a positive finite number, or a position is not finite — the
    /// database checks both before it builds an index.
    pub fn new(positions: &[[f64; 3]], cell: f64) -> Self {
        assert!(
            cell.is_finite() && cell > 0.0,
            "grid cell must be positive, got {cell}"
        );
        assert!(
            positions.iter().flatten().all(|v| v.is_finite()),
            "positions must be finite"
        );
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if positions.is_empty() {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        let mut cell = cell;
        let dims = loop {
            let d = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / cell).floor() as usize + 1);
            if d[0].saturating_mul(d[1]).saturating_mul(d[2]) <= MAX_CELLS {
                break d;
            }
            cell *= 2.0;
        };
        let n_cells = dims[0] * dims[1] * dims[2];
        let cell_of = |p: &[f64; 3]| {
            let c = [0, 1, 2].map(|k| (((p[k] - lo[k]) / cell).floor() as usize).min(dims[k] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let mut counts = vec![0u32; n_cells + 1];
        for p in positions {
            counts[cell_of(p) + 1] += 1;
        }
        for c in 0..n_cells {
            counts[c + 1] += counts[c];
        }
        let offsets = counts.clone();
        let mut fill = counts;
        let mut ids = vec![0u32; positions.len()];
        let mut sorted = vec![[0.0; 3]; positions.len()];
        for (i, p) in positions.iter().enumerate() {
            let c = cell_of(p);
            let slot = fill[c] as usize;
            ids[slot] = i as u32;
            sorted[slot] = *p;
            fill[c] += 1;
        }
        Self {
            origin: lo,
            cell,
            dims,
            offsets,
            ids,
            sorted,
        }
    }

    /// Number of indexed positions.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether no position is indexed.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// The side of a cell in metres (possibly larger than asked, see [`GridIndex::new`]).
    pub fn cell_size(&self) -> f64 {
        self.cell
    }
}

impl RadiusSearch for GridIndex {
    fn within(&self, centre: [f64; 3], radius: f64, out: &mut Vec<u32>) {
        if self.ids.is_empty()
            || radius.is_nan()
            || radius < 0.0
            || centre.iter().any(|v| !v.is_finite())
        {
            return;
        }
        let r2 = radius * radius;
        // Cell range overlapping the query's bounding cube, clamped to the grid.
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        for k in 0..3 {
            let a = ((centre[k] - radius - self.origin[k]) / self.cell).floor();
            let b = ((centre[k] + radius - self.origin[k]) / self.cell).floor();
            if b < 0.0 || a > (self.dims[k] - 1) as f64 {
                return;
            }
            lo[k] = a.max(0.0) as usize;
            hi[k] = (b as usize).min(self.dims[k] - 1);
        }
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                // Cells along x are adjacent in memory: one contiguous run per (y, z) row.
                let row = (z * self.dims[1] + y) * self.dims[0];
                let start = self.offsets[row + lo[0]] as usize;
                let end = self.offsets[row + hi[0] + 1] as usize;
                for s in start..end {
                    if dist2(self.sorted[s], centre) <= r2 {
                        out.push(self.ids[s]);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sorted(mut v: Vec<u32>) -> Vec<u32> {
        v.sort_unstable();
        v
    }

    proptest! {
        #[test]
        fn grid_equals_brute_force(
            pts in prop::collection::vec(prop::array::uniform3(-3.0f64..3.0), 0..300),
            queries in prop::collection::vec(prop::array::uniform3(-4.0f64..4.0), 1..20),
            cell in 0.05f64..2.0,
            radius in 0.0f64..1.5,
        ) {
            let grid = GridIndex::new(&pts, cell);
            let brute = BruteForce::new(&pts);
            for q in queries {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                grid.within(q, radius, &mut a);
                brute.within(q, radius, &mut b);
                prop_assert_eq!(sorted(a), sorted(b));
            }
        }

        #[test]
        fn boundary_is_inclusive(c in prop::array::uniform3(-320i32..320), axis in 0usize..3, r in 1i32..64) {
            // Dyadic values so that the distance is exactly r in floating point.
            let c = c.map(|v| v as f64 / 64.0);
            let r = r as f64 / 64.0;
            let mut p = c;
            p[axis] += r;
            let grid = GridIndex::new(&[p], r);
            let mut out = Vec::new();
            grid.within(c, r, &mut out);
            prop_assert_eq!(out, vec![0]);
        }
    }

    #[test]
    fn empty_and_far_queries() {
        let mut out = Vec::new();
        GridIndex::new(&[], 0.2).within([0.0; 3], 1.0, &mut out);
        assert!(out.is_empty());
        let g = GridIndex::new(&[[0.0; 3], [0.1, 0.0, 0.0]], 0.2);
        g.within([10.0, 0.0, 0.0], 0.2, &mut out);
        assert!(out.is_empty());
        g.within([0.05, 0.0, 0.0], 0.2, &mut out);
        assert_eq!(sorted(out), vec![0, 1]);
    }

    #[test]
    fn huge_extent_caps_cells() {
        let g = GridIndex::new(&[[0.0; 3], [1e4, 1e4, 1e4]], 0.01);
        assert!(g.dims.iter().product::<usize>() <= MAX_CELLS);
        let mut out = Vec::new();
        g.within([1e4, 1e4, 1e4], 0.01, &mut out);
        assert_eq!(out, vec![1]);
    }
}
