//! A grayscale image as a height field over texture coordinates, with the min-max pyramid that
//! gives its bounds.

use std::path::{Path, PathBuf};

use glam::Vec2;

use super::noise::lerp;
use super::{BasePoint, BaseTriangle, Displacement, EPS};
use crate::error::{Error, Result};

// Height map
// ---------------------------------------------------------------------------------------------

/// The path reported for height maps built from in-memory texels.
const IN_MEMORY: &str = "<in-memory texels>";

/// A grayscale image as a height field over the mesh's texture coordinates:
/// `h = offset + amplitude · texel`, with the texel value in [0, 1] (8-bit values / 255, 16-bit
/// values / 65535), sampled bilinearly.
///
/// Conventions: `u` runs left to right and `v` **bottom to top**: `v = 0` is the bottom edge of the
/// image (its last row), `v = 1` the top (its first row), as in OpenGL and OBJ files. Texel
/// `(column i, row j from the bottom)` has its centre at `((i + ½)/width, (j + ½)/height)`.
/// Addressing is **clamp-to-edge**: outside the centres of the border texels the border value
/// is held, so `uv` outside [0, 1]² never wraps.
///
/// Bounds are the min/max of the texels touched by the bilinear footprint of the triangle's uv
/// bounding box, scaled like the heights; they are exact in the sense that the sampled heights
/// use the same monotone f32 operations. The min/max over that texel rectangle comes from a
/// min-max pyramid built with the map (about a third as many entries as texels, each a min and a
/// max: two thirds of the texels' memory), in a few dozen lookups typically and at most about
/// the rectangle's perimeter, never a scan of its area (see [`HeightMap::texel_range`]).
#[derive(Debug, Clone, PartialEq)]
pub struct HeightMap {
    width: u32,
    height: u32,
    /// Rows bottom to top, 16-bit (8-bit images scaled by 257, exact).
    texels: Vec<u16>,
    amplitude: f32,
    offset: f32,
    /// `amplitude / 65535`: applied to a 16-bit texel value.
    scale: f32,
    /// The min-max pyramid over `texels`, levels 1, 2, … (level 0 is `texels`).
    pyramid: Vec<PyramidLevel>,
}

impl HeightMap {
    /// Reads a grayscale image (any format the `image` crate is built with; PNG here) of 8 or 16
    /// bits, with or without alpha (alpha is ignored).
    ///
    /// # Errors
    /// [`Error::HeightMap`] naming the path: an unreadable file, undecodable data, a colour
    /// image (the reason names its colour type), or zero size.
    pub fn open(path: impl AsRef<Path>, amplitude: f32, offset: f32) -> Result<HeightMap> {
        let path = path.as_ref();
        let fail = |reason: String| Error::HeightMap {
            path: path.to_path_buf(),
            reason,
        };
        let image = image::ImageReader::open(path)
            .map_err(|e| fail(format!("cannot read file: {e}")))?
            .with_guessed_format()
            .map_err(|e| fail(format!("cannot read file: {e}")))?
            .decode()
            .map_err(|e| fail(format!("cannot decode image: {e}")))?;
        let (width, height) = (image.width(), image.height());
        let texels: Vec<u16> = match image {
            image::DynamicImage::ImageLuma8(b) => {
                b.into_raw().into_iter().map(|v| v as u16 * 257).collect()
            }
            image::DynamicImage::ImageLumaA8(b) => b
                .into_raw()
                .chunks_exact(2)
                .map(|p| p[0] as u16 * 257)
                .collect(),
            image::DynamicImage::ImageLuma16(b) => b.into_raw(),
            image::DynamicImage::ImageLumaA16(b) => {
                b.into_raw().chunks_exact(2).map(|p| p[0]).collect()
            }
            other => {
                return Err(fail(format!(
                    "not a grayscale image: colour type {:?} (expected L8, L16, La8 or La16; \
                     convert the image to grayscale)",
                    other.color()
                )));
            }
        };
        Self::build(width, height, texels, amplitude, offset, path)
    }

    /// A height map from 16-bit texels in row-major order, **top row first** (as images are
    /// stored), `width · height` of them; texel value `t` means `t / 65535`.
    pub fn from_luma16(
        width: u32,
        height: u32,
        texels: Vec<u16>,
        amplitude: f32,
        offset: f32,
    ) -> Result<HeightMap> {
        Self::build(
            width,
            height,
            texels,
            amplitude,
            offset,
            Path::new(IN_MEMORY),
        )
    }

    /// A height map from 8-bit texels in row-major order, top row first; `t` means `t / 255`.
    pub fn from_luma8(
        width: u32,
        height: u32,
        texels: &[u8],
        amplitude: f32,
        offset: f32,
    ) -> Result<HeightMap> {
        let texels = texels.iter().map(|&v| v as u16 * 257).collect();
        Self::build(
            width,
            height,
            texels,
            amplitude,
            offset,
            Path::new(IN_MEMORY),
        )
    }

    fn build(
        width: u32,
        height: u32,
        mut texels: Vec<u16>,
        amplitude: f32,
        offset: f32,
        path: &Path,
    ) -> Result<HeightMap> {
        let fail = |reason: String| Error::HeightMap {
            path: PathBuf::from(path),
            reason,
        };
        if width == 0 || height == 0 {
            return Err(fail(format!("image has zero size ({width} x {height})")));
        }
        let expected = (width as usize).checked_mul(height as usize);
        if expected != Some(texels.len()) {
            return Err(fail(format!(
                "{width} x {height} image needs {width}·{height} texels, got {}",
                texels.len()
            )));
        }
        if !amplitude.is_finite() || !offset.is_finite() {
            return Err(fail(format!(
                "amplitude {amplitude} and offset {offset} must be finite"
            )));
        }
        // Store rows bottom to top so that row index = v · height − ½.
        let w = width as usize;
        for j in 0..height as usize / 2 {
            let (top, bottom) = texels.split_at_mut((height as usize - 1 - j) * w);
            top[j * w..(j + 1) * w].swap_with_slice(&mut bottom[..w]);
        }
        let pyramid = build_pyramid(width as usize, height as usize, &texels);
        Ok(HeightMap {
            width,
            height,
            texels,
            amplitude,
            offset,
            scale: amplitude / 65535.0,
            pyramid,
        })
    }

    /// Image size in texels, `(width, height)`.
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Height of a texel value 1 above a texel value 0.
    pub fn amplitude(&self) -> f32 {
        self.amplitude
    }

    /// Height of a texel value 0.
    pub fn offset(&self) -> f32 {
        self.offset
    }

    /// The 16-bit value at column `i`, row `j` counted from the bottom.
    #[inline]
    fn texel(&self, i: usize, j: usize) -> f32 {
        self.texels[j * self.width as usize + i] as f32
    }

    /// Texel-space coordinate along one axis, clamped to the border centres (NaN goes to 0).
    #[inline]
    fn coord(t: f32, n: u32) -> f32 {
        (t * n as f32 - 0.5).max(0.0).min((n - 1) as f32)
    }

    /// `offset + amplitude · value/65535`, monotone in `value`.
    #[inline]
    fn scaled(&self, value: f32) -> f32 {
        self.offset + self.scale * value
    }

    /// The bilinearly interpolated height at a texture coordinate.
    #[inline]
    pub fn sample(&self, uv: Vec2) -> f32 {
        let x = Self::coord(uv.x, self.width);
        let y = Self::coord(uv.y, self.height);
        let (i0, j0) = (x as usize, y as usize);
        let i1 = (i0 + 1).min(self.width as usize - 1);
        let j1 = (j0 + 1).min(self.height as usize - 1);
        let (fx, fy) = (x - i0 as f32, y - j0 as f32);
        let bottom = lerp(self.texel(i0, j0), self.texel(i1, j0), fx);
        let top = lerp(self.texel(i0, j1), self.texel(i1, j1), fx);
        self.scaled(lerp(bottom, top, fy))
    }

    /// The texel index range `[first, last]` that bilinear samples at coordinates in `[lo, hi]`
    /// give nonzero weight: `[⌊x_min⌋, ⌈x_max⌉]` in clamped texel space.
    fn footprint(lo: f32, hi: f32, n: u32) -> (usize, usize) {
        // A small widening covers the rounding of interpolated sample coordinates.
        let pad = 8.0 * EPS * lo.abs().max(hi.abs()).max(1.0);
        let first = Self::coord(lo - pad, n) as usize;
        // The right-hand neighbour of texel k has weight 0 at x = k exactly (`a + 0·(b − a) = a`),
        // so the footprint ends at ⌈x_max⌉; `coord` already clamps it to the last texel.
        let last = Self::coord(hi + pad, n).ceil() as usize;
        (first, last)
    }
}

impl Displacement for HeightMap {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        self.sample(at.uv)
    }

    fn bounds(&self, t: &BaseTriangle) -> [f32; 2] {
        let [a, b, c] = t.uvs;
        let (lo, hi) = (a.min(b).min(c), a.max(b).max(c));
        if !(lo.is_finite() && hi.is_finite()) {
            // NaN coordinates sample the corner texel, infinite ones an edge: use everything.
            return self.range(0, self.width as usize - 1, 0, self.height as usize - 1);
        }
        let (i0, i1) = Self::footprint(lo.x, hi.x, self.width);
        let (j0, j1) = Self::footprint(lo.y, hi.y, self.height);
        self.range(i0, i1, j0, j1)
    }
}

impl HeightMap {
    /// Scaled min/max over the texel rectangle `[i0, i1] × [j0, j1]`.
    fn range(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> [f32; 2] {
        let [min, max] = self.texel_range(i0, i1, j0, j1);
        let (a, b) = (self.scaled(min as f32), self.scaled(max as f32));
        [a.min(b), a.max(b)]
    }

    /// The smallest and largest 16-bit texel value over columns `i0..=i1` and rows `j0..=j1`
    /// (rows counted from the bottom), exactly, from the min-max pyramid.
    ///
    /// The query starts at the coarsest level where the rectangle meets at most 2 x 2 blocks
    /// and descends level by level: a block inside the rectangle contributes its min and max, a
    /// block straddling its border is opened (its children at the next level examined) only if
    /// its own min-max range reaches beyond what has been found so far. So a query costs a
    /// handful of lookups when the extremes lie well inside, and at worst the blocks along the
    /// rectangle's border, O(width + height) lookups, never a scan of its area.
    ///
    /// Panics if the rectangle is empty or leaves the image.
    pub fn texel_range(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> [u16; 2] {
        self.texel_range_counted(i0, i1, j0, j1).0
    }

    /// [`texel_range`](Self::texel_range) and the number of pyramid entries it looked at.
    fn texel_range_counted(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> ([u16; 2], usize) {
        let (w, h) = (self.width as usize, self.height as usize);
        assert!(
            i0 <= i1 && i1 < w && j0 <= j1 && j1 < h,
            "texel rectangle [{i0}, {i1}] x [{j0}, {j1}] outside {w} x {h}"
        );
        // The coarsest level at which the rectangle spans at most two blocks a side.
        let mut k = 0;
        while k < self.pyramid.len() && ((i1 >> k) - (i0 >> k) > 1 || (j1 >> k) - (j0 >> k) > 1) {
            k += 1;
        }
        let entry = |k: usize, x: usize, y: usize| -> [u16; 2] {
            if k == 0 {
                let v = self.texels[y * w + x];
                [v, v]
            } else {
                let level = &self.pyramid[k - 1];
                level.minmax[y * level.width + x]
            }
        };
        let mut range = [u16::MAX, 0u16];
        let mut lookups = 0;
        // Blocks at level k meeting the rectangle but not inside it.
        let mut frontier: Vec<(usize, usize)> = Vec::new();
        let mut next: Vec<(usize, usize)> = Vec::new();
        let inside = |k: usize, x: usize, y: usize| {
            x << k >= i0
                && ((x + 1) << k).min(w) - 1 <= i1
                && y << k >= j0
                && ((y + 1) << k).min(h) - 1 <= j1
        };
        let take = |[lo, hi]: &mut [u16; 2], [a, b]: [u16; 2]| {
            *lo = (*lo).min(a);
            *hi = (*hi).max(b);
        };
        for y in j0 >> k..=j1 >> k {
            for x in i0 >> k..=i1 >> k {
                if inside(k, x, y) {
                    take(&mut range, entry(k, x, y));
                    lookups += 1;
                } else {
                    frontier.push((x, y));
                }
            }
        }
        while !frontier.is_empty() {
            // k > 0 here: every texel meeting the rectangle is inside it.
            next.clear();
            let (cw, ch) = match k {
                1 => (w, h),
                _ => (self.pyramid[k - 2].width, self.pyramid[k - 2].height),
            };
            for &(x, y) in &frontier {
                let [a, b] = entry(k, x, y);
                lookups += 1;
                if a >= range[0] && b <= range[1] {
                    continue; // nothing in it can widen the range
                }
                let (ci0, ci1) = (
                    (2 * x).max(i0 >> (k - 1)),
                    (2 * x + 1).min(cw - 1).min(i1 >> (k - 1)),
                );
                let (cj0, cj1) = (
                    (2 * y).max(j0 >> (k - 1)),
                    (2 * y + 1).min(ch - 1).min(j1 >> (k - 1)),
                );
                for cy in cj0..=cj1 {
                    for cx in ci0..=ci1 {
                        if inside(k - 1, cx, cy) {
                            take(&mut range, entry(k - 1, cx, cy));
                            lookups += 1;
                        } else {
                            next.push((cx, cy));
                        }
                    }
                }
            }
            std::mem::swap(&mut frontier, &mut next);
            k -= 1;
        }
        (range, lookups)
    }
}

/// One level `k ≥ 1` of a height map's min-max pyramid: the min and max texel of each
/// `2^k x 2^k` block (clipped at the image's right and top edges).
#[derive(Debug, Clone, PartialEq)]
struct PyramidLevel {
    width: usize,
    height: usize,
    minmax: Vec<[u16; 2]>,
}

/// The levels `1, 2, …` of the min-max pyramid over `texels` (`width x height`, row-major), up
/// to a single block: about a third as many entries as texels, each two `u16`.
fn build_pyramid(width: usize, height: usize, texels: &[u16]) -> Vec<PyramidLevel> {
    let mut levels: Vec<PyramidLevel> = Vec::new();
    let (mut w, mut h) = (width, height);
    while w > 1 || h > 1 {
        let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
        let prev = levels.last();
        let at = |x: usize, y: usize| match prev {
            None => [texels[y * w + x]; 2],
            Some(l) => l.minmax[y * w + x],
        };
        let mut minmax = Vec::with_capacity(nw * nh);
        for y in 0..nh {
            for x in 0..nw {
                let mut m = [u16::MAX, 0];
                for cy in 2 * y..(2 * y + 2).min(h) {
                    for cx in 2 * x..(2 * x + 2).min(w) {
                        let [a, b] = at(cx, cy);
                        m = [m[0].min(a), m[1].max(b)];
                    }
                }
                minmax.push(m);
            }
        }
        levels.push(PyramidLevel {
            width: nw,
            height: nh,
            minmax,
        });
        (w, h) = (nw, nh);
    }
    levels
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pyramid lookups per query on a 1024 x 1024 map, random rectangles: few on noise (the
    /// extremes found inside prune the border) and on a ramp (extremes at the corners), about
    /// the border's length at worst on a ridge (every row's maximum on the border).
    #[test]
    fn height_map_queries_look_at_few_pyramid_entries() {
        let n = 1024usize;
        let mut state = 0x9e37_79b9_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let noise: Vec<u16> = (0..n * n).map(|_| next() as u16).collect();
        let ramp: Vec<u16> = (0..n * n)
            .map(|k| ((k % n) * 40 + (k / n) * 20) as u16)
            .collect();
        // A ramp along x with noise across: every row's maximum is on the right border.
        let ridge: Vec<u16> = (0..n * n)
            .map(|k| ((k % n) * 60 + (next() % 50) as usize) as u16)
            .collect();
        for (name, texels) in [("noise", noise), ("ramp", ramp), ("ridge", ridge)] {
            let m = HeightMap::from_luma16(n as u32, n as u32, texels, 1.0, 0.0).unwrap();
            let (mut total, mut worst, mut worst_side) = (0, 0, 0);
            let queries = 2000;
            for _ in 0..queries {
                let side = 1 + (next() % 512) as usize;
                let (i0, j0) = (
                    (next() as usize) % (n - side + 1),
                    (next() as usize) % (n - side + 1),
                );
                let (_, lookups) = m.texel_range_counted(i0, i0 + side - 1, j0, j0 + side - 1);
                total += lookups;
                if lookups > worst {
                    (worst, worst_side) = (lookups, side);
                }
                assert!(
                    lookups <= 16 * side + 64,
                    "{name}: {lookups} lookups for side {side}"
                );
            }
            println!(
                "{name}: {:.1} lookups per query on average, at most {worst} (side {worst_side})",
                total as f64 / queries as f64
            );
        }
    }
}
