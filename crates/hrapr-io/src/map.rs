//! The geometric refiner's map: for every training image its pose, and its keypoints with
//! their descriptors and 3D points in world coordinates, in one safetensors file.
//!
//! Tensors: `keypoints` F32 `[N, 2]` (pixels, hrapr's convention: pixel centres at
//! half-integers), `points` F64 `[N, 3]` (world), `descriptors` U8 `[N, D]`, `offsets` U64
//! `[images + 1]` (image `i` owns rows `offsets[i]..offsets[i + 1]`), `poses` F64
//! `[images, 7]` (centre, camera-to-world `w x y z`). Header metadata: `format`
//! (`hrapr-map`), `format_version`, `header` (JSON: image names, the pinhole camera, how the
//! points were made, the descriptor's name and scale), `crc32` over every tensor and the header.
//!
//! ```
//! use hrapr_io::map::{Map, MapHeader, MapImage, PointSource};
//! use hrapr_geometry::{Intrinsics, Pose};
//! let header = MapHeader {
//!     intrinsics: Intrinsics::seven_scenes_like(64, 48),
//!     descriptor: "rootsift-u8".into(),
//!     descriptor_scale: 512.0,
//!     source: PointSource::Depth,
//!     settings: serde_json::json!({}),
//! };
//! let image = MapImage { name: "a.png".into(), pose: Pose::identity(),
//!     keypoints: vec![[1.5, 2.5]], points: vec![[0.0, 0.0, 2.0]], descriptors: vec![7; 128] };
//! let map = Map::new(header, vec![image], 128).unwrap();
//! let bytes = map.to_bytes().unwrap();
//! let back = Map::from_bytes(&bytes, "map.safetensors".as_ref()).unwrap();
//! assert_eq!(back.image(0).points, &[[0.0, 0.0, 2.0]]);
//! ```

use crate::FormatError;
use hrapr_geometry::{Intrinsics, Pose};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::Path;

/// The `format` a map file declares.
pub const FORMAT: &str = "hrapr-map";
/// The version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// Where a map's 3D points came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PointSource {
    /// The dataset's depth maps, read at each keypoint.
    Depth,
    /// Triangulated between training views with known poses.
    Triangulation,
    /// Depth where a frame has it, triangulation elsewhere.
    Mixed,
}

/// What a map says of itself besides its tensors.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapHeader {
    /// The pinhole camera every training image (and every query) is in.
    pub intrinsics: Intrinsics,
    /// The descriptor's name (`rootsift-u8`: RootSIFT, each value × `descriptor_scale`,
    /// rounded and saturated to a byte).
    pub descriptor: String,
    /// The factor the stored bytes carry.
    pub descriptor_scale: f64,
    /// How the 3D points were made.
    pub source: PointSource,
    /// The settings of the build (kept as written).
    pub settings: serde_json::Value,
}

/// One training image of a map, as given to [`Map::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct MapImage {
    /// The image's name in its dataset.
    pub name: String,
    /// Its camera-to-world pose.
    pub pose: Pose,
    /// Keypoints (pixels; centres at half-integers).
    pub keypoints: Vec<[f32; 2]>,
    /// Each keypoint's 3D point (world).
    pub points: Vec<[f64; 3]>,
    /// Descriptors, `keypoints.len() × dim` bytes.
    pub descriptors: Vec<u8>,
}

/// A borrowed view of one image of a map.
#[derive(Debug, Clone, Copy)]
pub struct MapImageRef<'a> {
    /// The image's name.
    pub name: &'a str,
    /// Its camera-to-world pose.
    pub pose: Pose,
    /// Keypoints.
    pub keypoints: &'a [[f32; 2]],
    /// 3D points.
    pub points: &'a [[f64; 3]],
    /// Descriptors, row-major `keypoints.len() × dim`.
    pub descriptors: &'a [u8],
}

/// A map: every training image's pose, keypoints, descriptors and 3D points.
#[derive(Debug, Clone, PartialEq)]
pub struct Map {
    header: MapHeader,
    names: Vec<String>,
    poses: Vec<Pose>,
    offsets: Vec<usize>,
    keypoints: Vec<[f32; 2]>,
    points: Vec<[f64; 3]>,
    descriptors: Vec<u8>,
    dim: usize,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct StoredHeader {
    names: Vec<String>,
    dim: usize,
    #[serde(flatten)]
    header: MapHeader,
}

impl Map {
    /// A map of `images` with `dim`-byte descriptors; refuses inconsistent lengths and
    /// non-finite values.
    pub fn new(header: MapHeader, images: Vec<MapImage>, dim: usize) -> Result<Self, String> {
        if dim == 0 {
            return Err("descriptor dimension 0".into());
        }
        let mut map = Map {
            header,
            names: Vec::with_capacity(images.len()),
            poses: Vec::with_capacity(images.len()),
            offsets: vec![0],
            keypoints: Vec::new(),
            points: Vec::new(),
            descriptors: Vec::new(),
            dim,
        };
        for im in images {
            let n = im.keypoints.len();
            if im.points.len() != n || im.descriptors.len() != n * dim {
                return Err(format!(
                    "{}: {n} keypoints, {} points, {} descriptor bytes (dim {dim})",
                    im.name,
                    im.points.len(),
                    im.descriptors.len()
                ));
            }
            map.names.push(im.name);
            map.poses.push(im.pose);
            map.keypoints.extend(im.keypoints);
            map.points.extend(im.points);
            map.descriptors.extend(im.descriptors);
            map.offsets.push(map.keypoints.len());
        }
        map.check_values().map(|()| map)
    }

    fn check_values(&self) -> Result<(), String> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !self
            .keypoints
            .iter()
            .all(|k| k[0].is_finite() && k[1].is_finite())
        {
            return Err("a keypoint is not finite".into());
        }
        if !self.points.iter().all(|p| finite(p)) {
            return Err("a 3D point is not finite".into());
        }
        if !(self.header.descriptor_scale.is_finite() && self.header.descriptor_scale > 0.0) {
            return Err("descriptor_scale must be a positive number".into());
        }
        Ok(())
    }

    /// The header.
    pub fn header(&self) -> &MapHeader {
        &self.header
    }

    /// Number of training images.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether the map holds no image.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Keypoints (with 3D points) over all images.
    pub fn total_points(&self) -> usize {
        self.keypoints.len()
    }

    /// Bytes of one descriptor.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Every image's pose, in map order.
    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// Each of `names`' image in the map (`None` where the map has no image of that name):
    /// a feature database's entries as map images.
    pub fn indices_of(&self, names: &[String]) -> Vec<Option<usize>> {
        let by_name: HashMap<&str, usize> = self
            .names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.as_str(), i))
            .collect();
        names
            .iter()
            .map(|n| by_name.get(n.as_str()).copied())
            .collect()
    }

    /// Image `i`.
    pub fn image(&self, i: usize) -> MapImageRef<'_> {
        let (a, b) = (self.offsets[i], self.offsets[i + 1]);
        MapImageRef {
            name: &self.names[i],
            pose: self.poses[i],
            keypoints: &self.keypoints[a..b],
            points: &self.points[a..b],
            descriptors: &self.descriptors[a * self.dim..b * self.dim],
        }
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let f32s = |v: &mut Vec<u8>, x: f32| v.extend_from_slice(&x.to_le_bytes());
        let f64s = |v: &mut Vec<u8>, x: f64| v.extend_from_slice(&x.to_le_bytes());
        let mut kp = Vec::with_capacity(self.keypoints.len() * 8);
        self.keypoints
            .iter()
            .flatten()
            .for_each(|&x| f32s(&mut kp, x));
        let mut pts = Vec::with_capacity(self.points.len() * 24);
        self.points
            .iter()
            .flatten()
            .for_each(|&x| f64s(&mut pts, x));
        let mut off = Vec::with_capacity(self.offsets.len() * 8);
        for &o in &self.offsets {
            off.extend_from_slice(&(o as u64).to_le_bytes());
        }
        let mut poses = Vec::with_capacity(self.poses.len() * 56);
        for p in &self.poses {
            let q = p.rotation.quaternion();
            for x in [p.centre.x, p.centre.y, p.centre.z, q.w, q.i, q.j, q.k] {
                f64s(&mut poses, x);
            }
        }
        let header = serde_json::to_string(&StoredHeader {
            names: self.names.clone(),
            dim: self.dim,
            header: self.header.clone(),
        })
        .map_err(|e| e.to_string())?;
        let (n, m) = (self.keypoints.len(), self.names.len());
        fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> Result<TensorView<'_>, String> {
            TensorView::new(dtype, shape, data).map_err(|e| format!("{e:?}"))
        }
        let tensors = vec![
            (
                "descriptors",
                view(Dtype::U8, vec![n, self.dim], &self.descriptors)?,
            ),
            ("keypoints", view(Dtype::F32, vec![n, 2], &kp)?),
            ("offsets", view(Dtype::U64, vec![m + 1], &off)?),
            ("points", view(Dtype::F64, vec![n, 3], &pts)?),
            ("poses", view(Dtype::F64, vec![m, 7], &poses)?),
        ];
        let crc = checksum(&header, &[&self.descriptors, &kp, &off, &pts, &poses]);
        let meta = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("format_version".to_string(), FORMAT_VERSION.to_string()),
            ("header".to_string(), header),
            ("crc32".to_string(), format!("{crc:08x}")),
        ]);
        safetensors::serialize(tensors, Some(meta)).map_err(|e| format!("{e:?}"))
    }

    /// Writes the map atomically.
    pub fn save(&self, path: &Path) -> Result<(), FormatError> {
        let bytes = self
            .to_bytes()
            .map_err(|m| FormatError::file(path, format!("cannot serialise the map: {m}")))?;
        crate::atomic::write_bytes_atomically(path, bytes)
    }

    /// Reads a map, checking its format, version, checksum, shapes and values.
    pub fn load(path: &Path) -> Result<Self, FormatError> {
        let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
        Self::from_bytes(&bytes, path)
    }

    /// Parses a map from a file's bytes; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, FormatError> {
        let bad = |m: String| FormatError::file(path, m);
        let st = SafeTensors::deserialize(bytes).map_err(|e| {
            bad(format!(
                "not a readable safetensors file (truncated?): {e:?}"
            ))
        })?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| bad(format!("{e:?}")))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("header lacks `{k}`")))
        };
        if get("format")? != FORMAT {
            return Err(bad(format!(
                "not an hrapr map (format `{}`)",
                get("format")?
            )));
        }
        if get("format_version")? != FORMAT_VERSION.to_string() {
            return Err(bad(format!(
                "map format version {}, this build reads version {FORMAT_VERSION}: rebuild it with `hrapr map build`",
                get("format_version")?
            )));
        }
        let header_json = get("header")?;
        let stored: StoredHeader =
            serde_json::from_str(&header_json).map_err(|e| bad(format!("header: {e}")))?;
        let tensor = |k: &str, dtype: Dtype| {
            let t = st
                .tensor(k)
                .map_err(|e| bad(format!("tensor `{k}`: {e:?}")))?;
            if t.dtype() != dtype {
                return Err(bad(format!(
                    "tensor `{k}` is {:?}, not {dtype:?}",
                    t.dtype()
                )));
            }
            Ok(t)
        };
        let desc = tensor("descriptors", Dtype::U8)?;
        let kp = tensor("keypoints", Dtype::F32)?;
        let off = tensor("offsets", Dtype::U64)?;
        let pts = tensor("points", Dtype::F64)?;
        let poses = tensor("poses", Dtype::F64)?;
        let crc = checksum(
            &header_json,
            &[desc.data(), kp.data(), off.data(), pts.data(), poses.data()],
        );
        if format!("{crc:08x}") != get("crc32")? {
            return Err(bad(format!(
                "checksum mismatch (stored {}, computed {crc:08x}): the file is corrupted",
                get("crc32")?
            )));
        }
        let (m, dim) = (stored.names.len(), stored.dim);
        let n = kp.shape().first().copied().unwrap_or(0);
        if dim == 0
            || desc.shape() != [n, dim]
            || kp.shape() != [n, 2]
            || pts.shape() != [n, 3]
            || off.shape() != [m + 1]
            || poses.shape() != [m, 7]
        {
            return Err(bad(format!(
                "shapes descriptors {:?}, keypoints {:?}, points {:?}, offsets {:?}, poses {:?} do not fit {m} images of dim {dim}",
                desc.shape(), kp.shape(), pts.shape(), off.shape(), poses.shape()
            )));
        }
        let offsets: Vec<usize> = off
            .data()
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")) as usize)
            .collect();
        if offsets[0] != 0 || offsets[m] != n || offsets.windows(2).any(|w| w[0] > w[1]) {
            return Err(bad(format!(
                "offsets must rise from 0 to the {n} keypoints"
            )));
        }
        let f64s: Vec<f64> = pts
            .data()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        let f32s: Vec<f32> = kp
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        let mut pose_list = Vec::with_capacity(m);
        for (i, c) in poses.data().chunks_exact(56).enumerate() {
            let v: Vec<f64> = c
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect();
            let pose = Pose::from_centre_wxyz([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]])
                .map_err(|e| bad(format!("pose of image {i} (`{}`): {e}", stored.names[i])))?;
            pose_list.push(pose);
        }
        let map = Map {
            header: stored.header,
            names: stored.names,
            poses: pose_list,
            offsets,
            keypoints: f32s.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            points: f64s.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            descriptors: desc.data().to_vec(),
            dim,
        };
        map.check_values().map_err(bad)?;
        Ok(map)
    }
}

fn checksum(header: &str, tensors: &[&[u8]]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(header.as_bytes());
    for t in tensors {
        h.update(t);
    }
    h.finalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Map {
        let header = MapHeader {
            intrinsics: Intrinsics::seven_scenes_like(64, 48),
            descriptor: "rootsift-u8".into(),
            descriptor_scale: 512.0,
            source: PointSource::Triangulation,
            settings: serde_json::json!({"k": 4}),
        };
        let image = |name: &str, n: usize| MapImage {
            name: name.into(),
            pose: Pose::from_centre_wxyz([1.0, 2.0, 3.0], [0.5, 0.5, 0.5, 0.5]).unwrap(),
            keypoints: (0..n).map(|i| [i as f32 + 0.5, 1.5]).collect(),
            points: (0..n).map(|i| [i as f64, 0.25, 4.0]).collect(),
            descriptors: (0..n * 4).map(|i| i as u8).collect(),
        };
        Map::new(header, vec![image("a", 3), image("b", 0), image("c", 2)], 4).unwrap()
    }

    #[test]
    fn a_map_reads_back_equal() {
        let map = sample();
        let back = Map::from_bytes(&map.to_bytes().unwrap(), "m".as_ref()).unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back.total_points(), 5);
        assert_eq!(back.image(1).keypoints.len(), 0);
        assert_eq!(back.image(2).points, &[[0.0, 0.25, 4.0], [1.0, 0.25, 4.0]]);
        assert_eq!(back.image(2).descriptors, &[0, 1, 2, 3, 4, 5, 6, 7]);
        assert!((back.image(0).pose.centre.y - 2.0).abs() < 1e-15);
        assert_eq!(back.header(), map.header());
        let names = ["c", "x", "a"].map(String::from);
        assert_eq!(back.indices_of(&names), vec![Some(2), None, Some(0)]);
    }

    #[test]
    fn a_flipped_byte_is_caught_and_the_file_named() {
        let mut bytes = sample().to_bytes().unwrap();
        let last = bytes.len() - 3;
        bytes[last] ^= 0x40;
        let e = Map::from_bytes(&bytes, "maps/room.safetensors".as_ref()).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("maps/room.safetensors") && msg.contains("checksum"),
            "{msg}"
        );
        let e = Map::from_bytes(&bytes[..bytes.len() / 2], "m".as_ref()).unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
    }

    proptest::proptest! {
        /// Any byte changed, any tail cut: an error or a map that holds together, never a
        /// panic (`fuzz/fuzz_targets/map.rs` runs the same on libFuzzer's inputs).
        #[test]
        fn damaged_files_are_errors_not_panics(at in 0usize..4096, byte in 0u8..=255, cut in 0usize..4096) {
            let bytes = sample().to_bytes().unwrap();
            let mut flipped = bytes.clone();
            let i = at % flipped.len();
            flipped[i] = byte;
            if let Ok(m) = Map::from_bytes(&flipped, "m".as_ref()) {
                for j in 0..m.len() {
                    let im = m.image(j);
                    proptest::prop_assert_eq!(im.points.len(), im.keypoints.len());
                }
            }
            let _ = Map::from_bytes(&bytes[..cut % bytes.len()], "m".as_ref());
        }
    }

    #[test]
    fn inconsistent_images_are_refused() {
        let header = sample().header().clone();
        let im = MapImage {
            name: "x".into(),
            pose: Pose::identity(),
            keypoints: vec![[0.5, 0.5]],
            points: vec![],
            descriptors: vec![0; 4],
        };
        assert!(Map::new(header.clone(), vec![im.clone()], 4).is_err());
        let nan = MapImage {
            points: vec![[f64::NAN, 0.0, 1.0]],
            ..im
        };
        assert!(Map::new(header, vec![nan], 4).is_err());
    }
}
