//! The cache of frozen activations that frozen, partial and adapted training (and the
//! calibration model, and DFNet's feature loss) train on: the fixed part of the network runs
//! once per (augmented) view and its output lives in a scratch file.

use burn::tensor::{Device, Tensor, TensorData};
use hrapr_io::dataset::{load_rgb, DatasetFrame};
use hrapr_io::rows::RowFile;
use indicatif::ProgressBar;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rayon::prelude::*;

use crate::data::{load_batch, to_vec};
use crate::efficientnet::{EfficientNet, HEAD_CHANNELS};
use crate::tract::TractBackbone;
use crate::LearnError;

/// Images per batch of the fixed part on burn; the augmentation seeds follow it.
pub(crate) const CACHE_BATCH: usize = 16;

/// Cached activations of the fixed part of the network: one `[C, H, W]` item per (frame, view),
/// views outermost (view 0 the centred crop). Pooled activations are `[1280, 1, 1]`. The items
/// live in a temporary file ([`RowFile`]): they grow with the dataset (61 KB a view at a
/// 224-pixel crop from Lite0's last stage), and training reads a batch of them at a time.
pub(crate) struct Cache {
    rows: RowFile,
    dims: [usize; 3],
}

/// Frames whose activations are held in memory at once while the cache is written.
const CACHE_CHUNK: usize = 256;

impl Cache {
    fn empty(dims: [usize; 3]) -> Result<Self, LearnError> {
        let rows = RowFile::new(dims.iter().product()).map_err(LearnError::Scratch)?;
        Ok(Cache { rows, dims })
    }

    fn push(&mut self, values: &[f32]) -> Result<(), LearnError> {
        self.rows.extend(values).map_err(LearnError::Scratch)
    }

    /// Adds the cached activations to a checkpoint key.
    pub(crate) fn digest_into(
        &self,
        key: &mut crate::checkpoint::KeyDigest,
    ) -> Result<(), LearnError> {
        key.add(&self.dims)
            .begin_f32s(self.rows.len() * self.rows.width());
        self.rows
            .for_each_block(CACHE_CHUNK, |_, block| {
                key.add_f32_values(block);
            })
            .map_err(LearnError::Scratch)
    }

    /// The fixed part's output for every (augmented) view of `frames`: the input of block
    /// `from_block`, or the pooled features with `None`. On the CPU it runs on tract, one image
    /// per core (several times faster than burn's batches; docs/performance.md); elsewhere on
    /// burn. Image `j` of a view is augmented with the seed burn's batch `j / 16` would give
    /// it, so both give the same views.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn of(
        backbone: &EfficientNet,
        frames: &[DatasetFrame],
        transform: &crate::data::ImageTransform,
        seed: u64,
        views: usize,
        from_block: Option<usize>,
        device: &Device,
        pb: &ProgressBar,
    ) -> Result<Self, LearnError> {
        let base = seed;
        let seed = |view: usize, batch: usize| {
            (view > 0).then(|| base ^ ((view as u64) << 40) ^ ((batch * CACHE_BATCH) as u64))
        };
        if *device == Device::flex() {
            let net = TractBackbone::new(backbone, transform.crop, from_block)?;
            let mut cache = Cache::empty(net.dims())?;
            for view in 0..views {
                for (c, chunk) in frames.chunks(CACHE_CHUNK).enumerate() {
                    let rows: Vec<Vec<f32>> = chunk
                        .par_iter()
                        .enumerate()
                        .map(|(k, f)| {
                            let j = c * CACHE_CHUNK + k;
                            let mut rng = seed(view, j / CACHE_BATCH).map(|s| {
                                StdRng::seed_from_u64(s.wrapping_add((j % CACHE_BATCH) as u64))
                            });
                            let x = transform.apply(&load_rgb(f)?, rng.as_mut());
                            let out = net
                                .forward(&x)
                                .map_err(|e| LearnError::file(&f.image, e.to_string()))?;
                            pb.inc(1);
                            Ok(out)
                        })
                        .collect::<Result<_, LearnError>>()?;
                    cache.push(&rows.concat())?;
                }
            }
            return Ok(cache);
        }
        let mut cache: Option<Cache> = None;
        for view in 0..views {
            for (k, chunk) in frames.chunks(CACHE_BATCH).enumerate() {
                let refs: Vec<&DatasetFrame> = chunk.iter().collect();
                let x = load_batch(&refs, transform, seed(view, k), device)?;
                cache = Some(append(cache, fixed_part(backbone, x, from_block))?);
                pb.inc(chunk.len() as u64);
            }
        }
        finished(cache, from_block)
    }

    /// The fixed part's output for in-memory images (one centred view each, no augmentation):
    /// the renderings a DFNet trains on. On tract on the CPU, elsewhere on burn.
    pub(crate) fn of_images(
        backbone: &EfficientNet,
        images: &[&image::RgbImage],
        transform: &crate::data::ImageTransform,
        from_block: Option<usize>,
        device: &Device,
        pb: &ProgressBar,
    ) -> Result<Self, LearnError> {
        if *device == Device::flex() {
            let net = TractBackbone::new(backbone, transform.crop, from_block)?;
            let mut cache = Cache::empty(net.dims())?;
            for chunk in images.chunks(CACHE_CHUNK) {
                let rows: Vec<Vec<f32>> = chunk
                    .par_iter()
                    .map(|img| {
                        let out = net.forward(&transform.apply(img, None))?;
                        pb.inc(1);
                        Ok(out)
                    })
                    .collect::<Result<_, LearnError>>()?;
                cache.push(&rows.concat())?;
            }
            return Ok(cache);
        }
        let c = transform.crop as usize;
        let mut cache: Option<Cache> = None;
        for chunk in images.chunks(CACHE_BATCH) {
            let planes: Vec<f32> = chunk
                .par_iter()
                .flat_map_iter(|img| transform.apply(img, None))
                .collect();
            let x = Tensor::<4>::from_data(TensorData::new(planes, [chunk.len(), 3, c, c]), device);
            cache = Some(append(cache, fixed_part(backbone, x, from_block))?);
            pb.inc(chunk.len() as u64);
        }
        finished(cache, from_block)
    }

    /// The items `picks` names as `(part, item)` of `parts` (all of the same dims), in order.
    pub(crate) fn gather(parts: &[&Cache], picks: &[(usize, usize)]) -> Result<Cache, LearnError> {
        let dims = parts.first().map_or([0; 3], |c| c.dims);
        let mut out = Cache::empty(dims)?;
        for &(part, item) in picks {
            let c = parts[part];
            debug_assert_eq!(c.dims, dims);
            out.push(&c.rows.row(item).map_err(LearnError::Scratch)?)?;
        }
        Ok(out)
    }

    /// The items of `self` followed by those of `other` (same dims).
    pub(crate) fn concat(mut self, other: &Cache) -> Result<Cache, LearnError> {
        if self.rows.is_empty() && self.dims != other.dims {
            self = Cache::empty(other.dims)?;
        }
        debug_assert_eq!(self.dims, other.dims);
        let mut failed = None;
        other
            .rows
            .for_each_block(CACHE_CHUNK, |_, block| {
                if failed.is_none() {
                    failed = self.rows.extend(block).err();
                }
            })
            .map_err(LearnError::Scratch)?;
        match failed {
            Some(e) => Err(LearnError::Scratch(e)),
            None => Ok(self),
        }
    }

    /// The items `idx`, in that order.
    pub(crate) fn subset(&self, idx: &[usize]) -> Result<Cache, LearnError> {
        let mut out = Cache::empty(self.dims)?;
        for chunk in idx.chunks(CACHE_CHUNK) {
            out.push(&self.rows.gather(chunk).map_err(LearnError::Scratch)?)?;
        }
        Ok(out)
    }

    pub(crate) fn len(&self) -> usize {
        self.rows.len()
    }

    /// Every item, one after another (for small caches: pooled features).
    pub(crate) fn to_vec(&self) -> Result<Vec<f32>, LearnError> {
        let mut out = vec![0f32; self.rows.len() * self.rows.width()];
        self.rows
            .read_into(0, &mut out)
            .map_err(LearnError::Scratch)?;
        Ok(out)
    }

    pub(crate) fn batch(&self, idx: &[usize], device: &Device) -> Result<Tensor<4>, LearnError> {
        let [c, h, w] = self.dims;
        let rows = self.rows.gather(idx).map_err(LearnError::Scratch)?;
        Ok(Tensor::<4>::from_data(
            TensorData::new(rows, [idx.len(), c, h, w]),
            device,
        ))
    }
}

/// The fixed part's output on burn as `[B, C, H, W]`: the input of block `from_block`, or the
/// pooled features as `[B, 1280, 1, 1]`.
fn fixed_part(backbone: &EfficientNet, x: Tensor<4>, from_block: Option<usize>) -> Tensor<4> {
    let n = x.dims()[0];
    match from_block {
        None => backbone.pooled(x).reshape([n, HEAD_CHANNELS, 1, 1]),
        Some(b) => backbone.early_features(x, b),
    }
}

/// The cache written on burn, or an empty one when there were no images.
fn finished(cache: Option<Cache>, from_block: Option<usize>) -> Result<Cache, LearnError> {
    match cache {
        Some(cache) => Ok(cache),
        None => Cache::empty(match from_block {
            None => [HEAD_CHANNELS, 1, 1],
            Some(_) => [0, 0, 0],
        }),
    }
}

/// `cache` (or a new one of `f`'s item shape) with the items of `f` (`[B, C, H, W]`) after its own.
fn append(cache: Option<Cache>, f: Tensor<4>) -> Result<Cache, LearnError> {
    let [_, c, h, w] = f.dims();
    let mut cache = match cache {
        Some(cache) => cache,
        None => Cache::empty([c, h, w])?,
    };
    cache.push(&to_vec(f))?;
    Ok(cache)
}

/// `[B, C, 1, 1]` → `[B, C]`.
pub(crate) fn flat(x: Tensor<4>) -> Tensor<2> {
    let [b, c, _, _] = x.dims();
    x.reshape([b, c])
}
