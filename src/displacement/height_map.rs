//! A grayscale image as a height field over texture coordinates, with the min-max pyramid that
//! gives its bounds.

use std::path::{Path, PathBuf};

use glam::Vec2;

use super::noise::lerp;
use super::{BasePoint, BaseTriangle, Displacement, EPS, POINT_LANES, PointLanes};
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
/// use the same monotone f32 operations. The min/max over that texel rectangle is a scan of its
/// texels when it is small (as for triangles covering a few texels), else comes from a min-max
/// pyramid built with the map (about a third as many entries as texels, each a min and a max:
/// two thirds of the texels' memory), in a few dozen loads typically and at most about the
/// rectangle's perimeter, never a scan of its area (see [`HeightMap::texel_range`]). Nothing is
/// allocated per query.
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

    /// [`sample`](Self::sample) at [`SAMPLE_LANES`] texture coordinates side by side, bit for
    /// bit: the same operations in the same order, lane by lane. Needs both dimensions at most
    /// [`LANE_DIMENSION`].
    #[inline]
    fn sample_lanes(&self, uv: [Vec2; SAMPLE_LANES]) -> [f32; SAMPLE_LANES] {
        use std::array::from_fn;
        // `⌊x⌋` for x in [0, 2^23), as `x as usize` gives it, without a conversion per lane:
        // adding 2^23 rounds to an integer (ulp 1) held in the mantissa bits.
        const MAGIC: f32 = (1 << 23) as f32;
        let floor = |x: f32| {
            let near = (x + MAGIC) - MAGIC;
            if near > x { near - 1.0 } else { near }
        };
        let index = |floor: f32| ((floor + MAGIC).to_bits() & 0x7f_ffff) as usize;
        let (w, h) = (self.width as usize, self.height as usize);
        let x: [f32; SAMPLE_LANES] = from_fn(|l| Self::coord(uv[l].x, self.width));
        let y: [f32; SAMPLE_LANES] = from_fn(|l| Self::coord(uv[l].y, self.height));
        let (x0, y0) = (x.map(floor), y.map(floor));
        let (i0, j0) = (x0.map(index), y0.map(index));
        let mut t = [[0u16; SAMPLE_LANES]; 4];
        for l in 0..SAMPLE_LANES {
            let i1 = (i0[l] + 1).min(w - 1);
            let (r0, r1) = (j0[l] * w, (j0[l] + 1).min(h - 1) * w);
            t[0][l] = self.texels[r0 + i0[l]];
            t[1][l] = self.texels[r0 + i1];
            t[2][l] = self.texels[r1 + i0[l]];
            t[3][l] = self.texels[r1 + i1];
        }
        let t = t.map(|t| t.map(f32::from));
        from_fn(|l| {
            let (fx, fy) = (x[l] - x0[l], y[l] - y0[l]);
            let bottom = lerp(t[0][l], t[1][l], fx);
            let top = lerp(t[2][l], t[3][l], fx);
            self.scaled(lerp(bottom, top, fy))
        })
    }

    /// The texel index range `[first, last]` that bilinear samples at coordinates in `[lo, hi]`
    /// give nonzero weight: `[⌊x_min⌋, ⌈x_max⌉]` in clamped texel space.
    fn footprint(lo: f32, hi: f32, n: u32) -> (usize, usize) {
        // A small widening covers the rounding of interpolated sample coordinates.
        let pad = 8.0 * EPS * lo.abs().max(hi.abs()).max(1.0);
        // Coordinates are clamped to [0, n - 1]: `as u32` is their floor.
        let first = Self::coord(lo - pad, n) as u32;
        // The right-hand neighbour of texel k has weight 0 at x = k exactly (`a + 0·(b − a) = a`),
        // so the footprint ends at ⌈x_max⌉, at most the last texel.
        let x = Self::coord(hi + pad, n);
        let floor = x as u32;
        let last = (floor + u32::from((floor as f32) < x)).min(n - 1);
        (first as usize, last as usize)
    }
}

impl Displacement for HeightMap {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        self.sample(at.uv)
    }

    fn heights(&self, at: &[BasePoint], out: &mut [f32]) {
        let mut rest = (at, &mut *out);
        if self.width <= LANE_DIMENSION && self.height <= LANE_DIMENSION {
            let mut ats = at.chunks_exact(SAMPLE_LANES);
            let mut outs = out.chunks_exact_mut(SAMPLE_LANES);
            for (a, o) in (&mut ats).zip(&mut outs) {
                o.copy_from_slice(&self.sample_lanes(std::array::from_fn(|l| a[l].uv)));
            }
            rest = (ats.remainder(), outs.into_remainder());
        }
        for (a, o) in rest.0.iter().zip(rest.1) {
            *o = self.sample(a.uv);
        }
    }

    fn heights_lanes(&self, at: &PointLanes, out: &mut [f32]) {
        if self.width <= LANE_DIMENSION && self.height <= LANE_DIMENSION {
            let uv = std::array::from_fn(|l| Vec2::new(at.uv[0][l], at.uv[1][l]));
            out.copy_from_slice(&self.sample_lanes(uv)[..out.len()]);
        } else {
            for (l, o) in out.iter_mut().enumerate() {
                *o = self.sample(at.point(l).uv);
            }
        }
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
    /// A small rectangle (at most `SCAN_CHUNKS` runs of `LANES` texels) is scanned, a row's
    /// texels side by side. A larger one is split at a pyramid level whose blocks are about a
    /// quarter of its shorter side: the blocks wholly inside it are scanned at that level, and
    /// each block straddling its border contributes the part inside the rectangle, found the
    /// same way, unless the block's own min-max range lies within what has been found so far
    /// (the corner texels are looked at first, which on smooth maps often holds the extremes).
    /// So a query costs a few runs when the extremes lie inside, and at worst the texels along
    /// the rectangle's border, O(width + height), never a scan of its area. Nothing is
    /// allocated.
    ///
    /// Panics if the rectangle is empty or leaves the image.
    pub fn texel_range(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> [u16; 2] {
        self.texel_range_counted(i0, i1, j0, j1).0
    }

    /// [`texel_range`](Self::texel_range) and the number of runs of [`LANES`] values and
    /// single entries it loaded.
    fn texel_range_counted(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> ([u16; 2], usize) {
        let (w, h) = (self.width as usize, self.height as usize);
        assert!(
            i0 <= i1 && i1 < w && j0 <= j1 && j1 < h,
            "texel rectangle [{i0}, {i1}] x [{j0}, {j1}] outside {w} x {h}"
        );
        let mut query = Query {
            map: self,
            range: [u16::MAX, 0],
            loads: 0,
        };
        let rect = [i0, i1, j0, j1];
        if !query.scanned(rect) {
            for (i, j) in [(i0, j0), (i1, j0), (i0, j1), (i1, j1)] {
                let v = self.texels[j * w + i];
                query.take([v, v]);
            }
            query.loads += 4;
            query.split(rect);
        }
        (query.range, query.loads)
    }
}

/// Texture coordinates [`HeightMap::sample_lanes`] samples side by side.
const SAMPLE_LANES: usize = POINT_LANES;

/// The largest width and height [`HeightMap::sample_lanes`] takes: texel-space coordinates
/// below 2^23.
const LANE_DIMENSION: u32 = 1 << 23;

/// Rectangles of at most this many runs of [`LANES`] texels (a row of `n` texels is
/// `⌈n / LANES⌉` runs) are scanned rather than split over the pyramid.
const SCAN_CHUNKS: usize = 32;

/// Values [`Lanes`] looks at side by side.
const LANES: usize = 8;

/// Every lane kept ([`Lanes::keep`]).
const KEEP_ALL: [u16; LANES] = [u16::MAX; LANES];

/// The running min and max of [`LANES`] columns of 16-bit values, each stored with its top bit
/// flipped as an `i16`: that keeps the order, and signed 16-bit min and max are single
/// instructions on every x86-64 processor (unsigned ones are not).
struct Lanes {
    lo: [i16; LANES],
    hi: [i16; LANES],
}

impl Lanes {
    const EMPTY: Lanes = Lanes {
        lo: [i16::MAX; LANES],
        hi: [i16::MIN; LANES],
    };

    /// All ones in lanes `skip..skip + len` (within `0..LANES`), zero in the others: the
    /// lanes from `skip` on and not from `skip + len` on, each a window of a constant (as data,
    /// so that the compiler keeps the masks in vector registers).
    #[inline]
    fn keep(skip: usize, len: usize) -> [u16; LANES] {
        const FROM: [u16; 2 * LANES] = {
            let mut m = [0; 2 * LANES];
            let mut l = LANES;
            while l < 2 * LANES {
                m[l] = u16::MAX;
                l += 1;
            }
            m
        };
        let from = &FROM[LANES - skip..][..LANES];
        let not_from = &FROM[LANES - (skip + len)..][..LANES];
        std::array::from_fn(|l| from[l] & !not_from[l])
    }

    /// Widens lane `l` by `v[l]` where `keep[l]` is all ones (`v` has [`LANES`] values).
    #[inline]
    fn take(&mut self, v: &[u16], keep: &[u16; LANES]) {
        let v: &[u16; LANES] = v.try_into().expect("a run of LANES values");
        for l in 0..LANES {
            // Lanes not kept become u16::MAX for the min and 0 for the max.
            let lo = ((v[l] | !keep[l]) ^ 0x8000) as i16;
            let hi = ((v[l] & keep[l]) ^ 0x8000) as i16;
            self.lo[l] = self.lo[l].min(lo);
            self.hi[l] = self.hi[l].max(hi);
        }
    }

    /// Widens the lanes by columns `c0..=c1` of rows `r0..=r1` of `data` (rows of `stride`
    /// values): value `(c, r)` goes to a lane of the parity of `c`. Returns the runs loaded.
    #[inline]
    fn scan(&mut self, data: &[u16], stride: usize, [c0, c1, r0, r1]: [usize; 4]) -> usize {
        let len = c1 - c0 + 1;
        if len >= LANES {
            // Whole runs, the last one overlapping its predecessor (min and max do not mind;
            // `len - LANES` has the parity of `len`, hence of `c0` when pairs are scanned).
            for r in r0..=r1 {
                let row = &data[r * stride + c0..=r * stride + c1];
                let mut x = 0;
                while x + LANES < len {
                    self.take(&row[x..x + LANES], &KEEP_ALL);
                    x += LANES;
                }
                self.take(&row[len - LANES..], &KEEP_ALL);
            }
            (r1 - r0 + 1) * len.div_ceil(LANES)
        } else if stride >= LANES {
            // One run a row holding the columns, the others masked out (`start` has the parity
            // of `c0` when pairs are scanned: `stride` and `LANES` are even).
            let start = c0.min(stride - LANES);
            let keep = Lanes::keep(c0 - start, len);
            for r in r0..=r1 {
                self.take(&data[r * stride + start..][..LANES], &keep);
            }
            r1 - r0 + 1
        } else {
            for r in r0..=r1 {
                for (c, &v) in (c0..).zip(&data[r * stride + c0..=r * stride + c1]) {
                    let (v, l) = ((v ^ 0x8000) as i16, c % 2);
                    self.lo[l] = self.lo[l].min(v);
                    self.hi[l] = self.hi[l].max(v);
                }
            }
            (r1 - r0 + 1) * len
        }
    }

    /// The min and max over all lanes, as 16-bit values.
    #[inline]
    fn range(&self) -> [u16; 2] {
        let lo = self.lo.into_iter().fold(i16::MAX, i16::min);
        let hi = self.hi.into_iter().fold(i16::MIN, i16::max);
        [lo as u16 ^ 0x8000, hi as u16 ^ 0x8000]
    }

    /// The min over the even lanes and the max over the odd ones: the range of pyramid
    /// entries (min, max) scanned as pairs of values.
    #[inline]
    fn pair_range(&self) -> [u16; 2] {
        let lo = self.lo.iter().step_by(2).copied().fold(i16::MAX, i16::min);
        let hi = self
            .hi
            .iter()
            .skip(1)
            .step_by(2)
            .copied()
            .fold(i16::MIN, i16::max);
        [lo as u16 ^ 0x8000, hi as u16 ^ 0x8000]
    }
}

/// A [`HeightMap::texel_range`] query under way: the range found so far and the runs and
/// entries loaded.
struct Query<'a> {
    map: &'a HeightMap,
    range: [u16; 2],
    loads: usize,
}

impl Query<'_> {
    /// Widens the range.
    #[inline]
    fn take(&mut self, [a, b]: [u16; 2]) {
        self.range = [self.range[0].min(a), self.range[1].max(b)];
    }

    /// Takes the texel rectangle `[i0, i1, j0, j1]` by scanning it if it is small; says
    /// whether it was.
    #[inline]
    fn scanned(&mut self, rect: [usize; 4]) -> bool {
        let [i0, i1, j0, j1] = rect;
        if (j1 - j0 + 1) * (i1 - i0 + 1).div_ceil(LANES) > SCAN_CHUNKS
            && !self.map.pyramid.is_empty()
        {
            return false;
        }
        let mut lanes = Lanes::EMPTY;
        self.loads += lanes.scan(&self.map.texels, self.map.width as usize, rect);
        self.take(lanes.range());
        true
    }

    /// Takes the texel rectangle `[i0, i1, j0, j1]`: scanned if small, else split at a
    /// pyramid level into the blocks inside it (scanned at that level) and the parts of those
    /// straddling its border (each taken the same way, unless the block's range is within the
    /// range found).
    fn split(&mut self, rect: [usize; 4]) {
        if self.scanned(rect) {
            return;
        }
        let map = self.map;
        let [i0, i1, j0, j1] = rect;
        let (sides, shorter) = ([i1 - i0 + 1, j1 - j0 + 1], (i1 - i0).min(j1 - j0) + 1);
        // Blocks a quarter of the shorter side, so that at least two of them fit across the
        // rectangle; a thin one gets blocks an eighth of its longer side, none inside it.
        let k = match shorter >= 8 {
            true => (shorter / 4).ilog2(),
            false => (sides[0].max(sides[1]) / 8).max(1).ilog2(),
        };
        let k = (k as usize).clamp(1, map.pyramid.len());
        let level = &map.pyramid[k - 1];
        let (w, h) = (map.width as usize, map.height as usize);
        // The blocks inside `[a0, a1]` of `n` texels, half open (blocks at the image's edge
        // end there).
        let inside = |a0: usize, a1: usize, n: usize| {
            let end = if a1 == n - 1 {
                ((n - 1) >> k) + 1
            } else {
                (a1 + 1) >> k
            };
            (a0.div_ceil(1 << k), end)
        };
        let (x0, x1) = inside(i0, i1, w);
        let (y0, y1) = inside(j0, j1, h);
        let interior = x0 < x1 && y0 < y1;
        if interior {
            let mut lanes = Lanes::EMPTY;
            let pairs = level.minmax.as_flattened();
            self.loads += lanes.scan(pairs, 2 * level.width, [2 * x0, 2 * x1 - 1, y0, y1 - 1]);
            self.take(lanes.pair_range());
        }
        for by in j0 >> k..=j1 >> k {
            if interior && (y0..y1).contains(&by) {
                for bx in (i0 >> k..x0).chain(x1..=i1 >> k) {
                    self.border(k, bx, by, rect);
                }
            } else {
                for bx in i0 >> k..=i1 >> k {
                    self.border(k, bx, by, rect);
                }
            }
        }
    }

    /// Takes the part inside `rect` of block `(x, y)` of level `k ≥ 1`, which straddles its
    /// border, unless the block's range lies within the range found.
    #[inline]
    fn border(&mut self, k: usize, x: usize, y: usize, rect: [usize; 4]) {
        let level = &self.map.pyramid[k - 1];
        let [a, b] = level.minmax[y * level.width + x];
        self.loads += 1;
        if a >= self.range[0] && b <= self.range[1] {
            return; // nothing in it can widen the range
        }
        let [i0, i1, j0, j1] = rect;
        self.split([
            (x << k).max(i0),
            (((x + 1) << k) - 1).min(i1),
            (y << k).max(j0),
            (((y + 1) << k) - 1).min(j1),
        ]);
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

    /// A xorshift generator for test data.
    fn rng(seed: u64) -> impl FnMut() -> u64 {
        let mut state = seed;
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        }
    }

    /// Texels of a `w x h` map, rows bottom first: noise, a ramp, a ridge (a ramp along x with
    /// noise across), and smooth hills.
    fn kinds(w: usize, h: usize, seed: u64) -> Vec<(&'static str, Vec<u16>)> {
        let mut next = rng(seed);
        let noise = (0..w * h).map(|_| next() as u16).collect();
        let ramp = (0..w * h)
            .map(|k| ((k % w) * 40 + (k / w) * 20) as u16)
            .collect();
        let ridge = (0..w * h)
            .map(|k| ((k % w) * 60 + (next() % 50) as usize) as u16)
            .collect();
        let hills = (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as f32 / 37.0, (k / w) as f32 / 23.0);
                (32768.0 + 30000.0 * x.sin() * y.cos()) as u16
            })
            .collect();
        vec![
            ("noise", noise),
            ("ramp", ramp),
            ("ridge", ridge),
            ("hills", hills),
        ]
    }

    /// The min and max of the texels of `[i0, i1] x [j0, j1]`, one by one.
    fn brute_force(m: &HeightMap, [i0, i1, j0, j1]: [usize; 4]) -> [u16; 2] {
        let w = m.width as usize;
        let mut range = [u16::MAX, 0];
        for j in j0..=j1 {
            for &v in &m.texels[j * w + i0..=j * w + i1] {
                range = [range[0].min(v), range[1].max(v)];
            }
        }
        range
    }

    /// Texel ranges equal a scan for rectangles of every kind the query treats differently:
    /// scanned (a run a row, several runs, rows narrower than a run), split (with and without
    /// blocks inside, thin ones), at the image's edges (clipped blocks), and the whole map.
    #[test]
    fn texel_ranges_equal_a_scan() {
        let mut next = rng(0x5eed);
        for (w, h) in [(1000, 700), (2048, 3), (5, 1500), (7, 7), (513, 257)] {
            for (name, texels) in kinds(w, h, next()) {
                let m = HeightMap::from_luma16(w as u32, h as u32, texels, 1.0, 0.0).unwrap();
                // Rows are stored bottom first; `from_luma16` takes them top first, which
                // only mirrors the data.
                let check = |rect: [usize; 4]| {
                    let [i0, i1, j0, j1] = rect;
                    let (range, loads) = m.texel_range_counted(i0, i1, j0, j1);
                    assert_eq!(range, brute_force(&m, rect), "{name} {w}x{h} {rect:?}");
                    let side = (i1 - i0).max(j1 - j0) + 1;
                    assert!(
                        loads <= 16 * side + 64,
                        "{name} {w}x{h} {rect:?}: {loads} loads"
                    );
                };
                check([0, w - 1, 0, h - 1]);
                for _ in 0..400 {
                    // Sides from 1 to the whole map, most of them small.
                    let mut side = |n: usize| {
                        let s = match next() % 4 {
                            0 => 1 + next() as usize % 8,
                            1 => 1 + next() as usize % 40,
                            2 => 1 + next() as usize % 300,
                            _ => 1 + next() as usize % n,
                        };
                        s.min(n)
                    };
                    let (sw, sh) = (side(w), side(h));
                    let i0 = match next() % 5 {
                        0 => 0,
                        1 => w - sw,
                        _ => next() as usize % (w - sw + 1),
                    };
                    let j0 = match next() % 5 {
                        0 => 0,
                        1 => h - sh,
                        _ => next() as usize % (h - sh + 1),
                    };
                    check([i0, i0 + sw - 1, j0, j0 + sh - 1]);
                }
            }
        }
    }

    /// `heights` gives bit for bit what `height` gives, for batches of every length (whole
    /// runs of lanes and the rest), at coordinates inside, on texel centres and edges, outside
    /// [0, 1] and not finite.
    #[test]
    fn heights_equal_height_bit_for_bit() {
        let mut next = rng(0xb17);
        let mut unit = move || (next() >> 40) as f32 / (1u64 << 24) as f32;
        for (w, h) in [
            (1, 1),
            (1, 7),
            (9, 1),
            (3, 2),
            (37, 23),
            (769, 385),
            (2048, 3),
        ] {
            let texels: Vec<u16> = (0..w * h).map(|k| (k as u16).wrapping_mul(40503)).collect();
            let m = HeightMap::from_luma16(w, h, texels, 0.16, -0.08).unwrap();
            let mut coordinate = |n: u32| match (unit() * 8.0) as u32 {
                0 => (unit() * n as f32).floor() / n as f32,
                1 => ((unit() * n as f32).floor() + 0.5) / n as f32,
                2 => unit() * 3.0 - 1.0,
                3 => [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, 1.0, -0.0]
                    [(unit() * 6.0) as usize],
                _ => unit(),
            };
            let points: Vec<BasePoint> = (0..600)
                .map(|_| BasePoint {
                    prim: 0,
                    bary: [1.0, 0.0, 0.0],
                    position: glam::Vec3::ZERO,
                    uv: Vec2::new(coordinate(w), coordinate(h)),
                })
                .collect();
            let mut start = 0;
            for len in (0..=19).cycle() {
                if start + len > points.len() {
                    break;
                }
                let at = &points[start..start + len];
                let mut out = vec![0.0; len];
                m.heights(at, &mut out);
                for (a, o) in at.iter().zip(&out) {
                    let expected = m.height(a);
                    assert_eq!(o.to_bits(), expected.to_bits(), "{w}x{h} at {:?}", a.uv);
                }
                start += len;
            }
        }
    }

    /// The bounds of small triangles, down to a fraction of a texel, hold the heights at points
    /// inside them, sampled as the mesh samples them (barycentric blends in f32), and are the
    /// range of the texels of the footprint.
    #[test]
    fn small_triangle_bounds_hold_their_heights() {
        let mut next = rng(0x7a1);
        let mut unit = move || (next() >> 40) as f32 / (1u64 << 24) as f32;
        for (name, texels) in kinds(300, 200, 3) {
            let m = HeightMap::from_luma16(300, 200, texels, -0.3, 0.1).unwrap();
            for _ in 0..3000 {
                let size = [0.0005, 0.003, 0.01, 0.05][(unit() * 4.0) as usize];
                let origin = Vec2::new(unit() * 1.2 - 0.1, unit() * 1.2 - 0.1);
                let uvs = [0; 3].map(|_| origin + size * Vec2::new(unit(), unit()));
                let t = BaseTriangle {
                    prim: 0,
                    positions: [glam::Vec3::ZERO; 3],
                    uvs,
                };
                let [lo, hi] = m.bounds(&t);
                for _ in 0..20 {
                    let (a, b) = (unit(), unit());
                    let (a, b) = if a + b > 1.0 {
                        (1.0 - a, 1.0 - b)
                    } else {
                        (a, b)
                    };
                    let uv = uvs[0] * (1.0 - a - b) + uvs[1] * a + uvs[2] * b;
                    let height = m.sample(uv);
                    assert!(
                        lo <= height && height <= hi,
                        "{name}: {height} outside [{lo}, {hi}] at {uv:?} of {uvs:?}"
                    );
                }
            }
        }
    }

    /// Loads (runs of values and single entries) per query on a 1024 x 1024 map, random
    /// rectangles: few on noise (the extremes found inside prune the border) and on a ramp
    /// (extremes at the corners), about the border's length at worst on a ridge (every row's
    /// maximum on the border).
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
                let (_, loads) = m.texel_range_counted(i0, i0 + side - 1, j0, j0 + side - 1);
                total += loads;
                if loads > worst {
                    (worst, worst_side) = (loads, side);
                }
                assert!(
                    loads <= 16 * side + 64,
                    "{name}: {loads} loads for side {side}"
                );
            }
            println!(
                "{name}: {:.1} loads per query on average, at most {worst} (side {worst_side})",
                total as f64 / queries as f64
            );
        }
    }
}
