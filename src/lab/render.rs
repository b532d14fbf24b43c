//! `render`: a shaded image of a scene through its camera, traced on all cores, with shadow
//! rays through Embree's occlusion queries, and a false-colour image of the depth difference
//! to a reference.

use std::ops::Range;
use std::time::Duration;

use glam::Vec3;
use rayon::prelude::*;

use crate::displacement::Displacement;
use crate::embree::{Hit, Ray, Scene};
use crate::lab::metrics;
use crate::lab::progress::{Step, in_blocks};
use crate::lab::scenes::Camera;
use crate::shading::Shader;

/// An RGB image, 8 bits per channel, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixels, 3 bytes each.
    pub rgb: Vec<u8>,
}

impl Image {
    /// Writes the image as a PNG.
    pub fn save(&self, path: &std::path::Path) -> crate::Result<()> {
        image::save_buffer(
            path,
            &self.rgb,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| crate::Error::InvalidArgument(format!("writing {}: {e}", path.display())))
    }

    /// The `width x height` pixels whose top left corner is `(x, y)`.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`](crate::Error::InvalidArgument) if the rectangle is empty or
    /// leaves the image.
    pub fn crop(&self, x: u32, y: u32, width: u32, height: u32) -> crate::Result<Image> {
        let fits = |at: u32, len: u32, size: u32| len > 0 && at.checked_add(len) <= Some(size);
        if !(fits(x, width, self.width) && fits(y, height, self.height)) {
            return Err(crate::Error::InvalidArgument(format!(
                "the crop {width}x{height}+{x}+{y} leaves the {}x{} image",
                self.width, self.height
            )));
        }
        let rgb = (y..y + height)
            .flat_map(|row| {
                let start = 3 * (row * self.width + x) as usize;
                self.rgb[start..start + 3 * width as usize].iter().copied()
            })
            .collect();
        Ok(Image { width, height, rgb })
    }
}

/// A rendered frame: the image, the primary hits and how long each pass took.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The shaded image.
    pub image: Image,
    /// The primary rays, row by row.
    pub rays: Vec<Ray>,
    /// Their hits.
    pub hits: Vec<Option<Hit>>,
    /// Tracing the primary rays (all cores).
    pub primary: Duration,
    /// Computing the shading normals of the hits (all cores).
    pub shading: Duration,
    /// Shading and the shadow rays (all cores).
    pub shadow: Duration,
    /// Shadow rays traced.
    pub shadow_rays: u64,
}

/// Which normal a hit is lit with.
pub trait Normals: Sync {
    /// The unit shading normal at `hit`, on either side; `None`: the hit's geometric normal.
    fn normal(&self, hit: &Hit) -> Option<Vec3>;
}

/// Lights every hit with its geometric normal (the microtriangle's, for the walk: faceted).
#[derive(Debug, Clone, Copy, Default)]
pub struct Geometric;

impl Normals for Geometric {
    fn normal(&self, _hit: &Hit) -> Option<Vec3> {
        None
    }
}

/// Lights the hits of geometry `geom_id` with the displaced surface's smooth normal.
pub struct Smooth<D: Displacement> {
    /// The walk geometry's id in the scene.
    pub geom_id: u32,
    /// The shader of its mesh.
    pub shader: Shader<D>,
}

impl<D: Displacement> Normals for Smooth<D> {
    fn normal(&self, hit: &Hit) -> Option<Vec3> {
        if hit.geom_id != self.geom_id {
            return None;
        }
        self.shader
            .shade(hit.prim_id, hit.u, hit.v)
            .ok()
            .map(|s| s.normal)
    }
}

/// The direction towards the light (a sun from the upper left, behind the camera's shoulder).
pub fn light_dir(camera: &Camera) -> Vec3 {
    let f = (camera.target - camera.eye).normalize();
    let r = f.cross(camera.up).normalize();
    (camera.up * 1.6 - r * 0.9 - f * 0.7).normalize()
}

fn to_u8(x: f32) -> u8 {
    // A plain gamma 2.2.
    (x.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8
}

/// Bands of rows each pass of [`render`] reports.
const BANDS: u32 = 64;

/// Runs `work` on the rays of the image, `width` a row, band after band of rows, reporting
/// the rows done of stage `stage` to `progress`; returns the time spent in `work`.
pub fn by_rows(
    width: u32,
    height: u32,
    stage: &str,
    progress: &mut dyn FnMut(Step),
    mut work: impl FnMut(Range<usize>),
) -> Duration {
    let w = width as usize;
    let band = height.div_ceil(BANDS) as usize;
    in_blocks(height as usize, band, stage, progress, |rows| {
        work(rows.start * w..rows.end * w)
    })
}

/// Renders `scene` through `camera` at `width x height`: one primary ray per pixel, then one
/// shadow ray (occluded) per hit; Lambertian shading with a sun and a sky ambient term, lit
/// with the normals `normals` gives. `offset` is how far shadow rays start above the surface
/// (a small fraction of the scene), along the geometric normal. Each pass (primary rays,
/// shading normals, shading and shadow rays) reports the rows it has done to `progress`.
pub fn render(
    scene: &Scene,
    camera: &Camera,
    width: u32,
    height: u32,
    offset: f32,
    normals: &dyn Normals,
    progress: &mut dyn FnMut(Step),
) -> Frame {
    let rays = metrics::camera_rays(camera, width, height);
    let mut hits = Vec::with_capacity(rays.len());
    let primary = by_rows(width, height, "primary rays", progress, |r| {
        hits.extend(metrics::trace(scene, &rays[r]).0)
    });
    let light = light_dir(camera);
    let mut shading: Vec<Option<Vec3>> = Vec::with_capacity(rays.len());
    let shading_time = by_rows(width, height, "shading normals", progress, |r| {
        shading.par_extend(
            hits[r]
                .par_iter()
                .map(|h| h.as_ref().and_then(|h| normals.normal(h))),
        )
    });
    let shade = |ray: &Ray, hit: &Option<Hit>, smooth: &Option<Vec3>| {
        let d = ray.dir.normalize();
        let Some(h) = hit else {
            // Sky: a gradient by the ray's elevation.
            let e = d.dot(camera.up).clamp(-1.0, 1.0) * 0.5 + 0.5;
            return [0.55 + 0.2 * e, 0.62 + 0.2 * e, 0.72 + 0.25 * e];
        };
        let mut ng = h.ng.normalize_or_zero();
        let mut n = smooth.unwrap_or(ng);
        if ng.dot(d) > 0.0 {
            ng = -ng;
        }
        // The shading normal on the viewer's side of the surface.
        if n.dot(ng) < 0.0 {
            n = -n;
        }
        let p = ray.at(h.t);
        let lit = n.dot(light);
        let sun = if lit > 0.0 && ng.dot(light) > 0.0 {
            let shadow = Ray::new(p + ng * offset, light);
            if scene.occluded1(&shadow) { 0.0 } else { lit }
        } else {
            0.0
        };
        let sky = 0.25 + 0.15 * n.dot(camera.up);
        let albedo = [0.78, 0.66, 0.52];
        let e = 0.95 * sun + sky;
        [albedo[0] * e, albedo[1] * e, albedo[2] * e]
    };
    let mut shaded: Vec<[f32; 3]> = Vec::with_capacity(rays.len());
    let shadow = by_rows(width, height, "shadow rays", progress, |r| {
        shaded.par_extend(
            rays[r.clone()]
                .par_iter()
                .zip(hits[r.clone()].par_iter())
                .zip(shading[r].par_iter())
                .map(|((ray, hit), smooth)| shade(ray, hit, smooth)),
        )
    });
    let shadow_rays = hits.iter().filter(|h| h.is_some()).count() as u64;
    let rgb = shaded.iter().flat_map(|c| c.map(to_u8)).collect();
    Frame {
        image: Image { width, height, rgb },
        rays,
        hits,
        primary,
        shading: shading_time,
        shadow,
        shadow_rays,
    }
}

/// A colour map from 0 (dark blue) through cyan, green and yellow to 1 (red).
fn ramp(x: f32) -> [u8; 3] {
    let stops: [[f32; 3]; 5] = [
        [0.05, 0.05, 0.35],
        [0.0, 0.6, 0.9],
        [0.1, 0.75, 0.2],
        [0.95, 0.85, 0.1],
        [0.85, 0.1, 0.05],
    ];
    let x = x.clamp(0.0, 1.0) * (stops.len() - 1) as f32;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f32;
    let c = [0, 1, 2].map(|k| stops[i][k] + f * (stops[i + 1][k] - stops[i][k]));
    c.map(|v| (v * 255.0).round() as u8)
}

/// False colour of the depth difference `|t - t_ref| · |dir| / diagonal` per pixel on a log
/// scale from `1e-7` (dark blue) to `1e-2` (red); white where one hits and the other misses,
/// black where both miss.
pub fn depth_diff(
    hits: &[Option<Hit>],
    reference: &[Option<Hit>],
    rays: &[Ray],
    diagonal: f64,
    width: u32,
    height: u32,
) -> Image {
    let rgb = hits
        .iter()
        .zip(reference)
        .zip(rays)
        .flat_map(|((h, r), ray)| match (h, r) {
            (None, None) => [0, 0, 0],
            (Some(_), None) | (None, Some(_)) => [255, 255, 255],
            (Some(h), Some(r)) => {
                let e = (h.t as f64 - r.t as f64).abs() * ray.dir.as_dvec3().length() / diagonal;
                let x = ((e.max(1e-12).log10() + 7.0) / 5.0) as f32;
                ramp(x)
            }
        })
        .collect();
    Image { width, height, rgb }
}
