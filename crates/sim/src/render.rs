//! Ray-cast rendering of a [`Snapshot`]: equirectangular RGB / range / class panoramas, the
//! raw PAL annulus through an `ocam` [`SyntheticPal`], a Livox-Mid-360-like LiDAR scan and
//! the simulated segmentation confidence map. Work is split over all cores by image rows
//! (or point ranges); every pixel depends only on its own ray, so the output does not
//! depend on the thread count.

use glam::{DMat3, DVec2, Vec3};
use ocam::{Equirect, SyntheticPal};

use crate::class::{SimClass, Taxonomy};
use crate::geom::Ray;
use crate::parallel::par_chunks;
use crate::rng::hash01;
use crate::world::{Look, Pose, Snapshot, SurfaceHit, TimeOfDay, Weather};

/// Rays longer than this (metres) see the sky: a `0` range ("no return").
pub const MAX_RANGE: f32 = 250.0;

/// An ER camera: the grid-frame unit direction of every pixel centre of an [`Equirect`]
/// (computed once, f32).
#[derive(Clone, Debug)]
pub struct ErCamera {
    er: Equirect,
    dirs: Vec<Vec3>,
}

/// One rendered ER frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ErImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Metric range along each pixel's ray (metres), 0 = no return (sky).
    pub depth: Vec<f32>,
    /// [`SimClass`] code of each pixel (`SimClass as u8`), 0 = none (sky).
    pub class: Vec<u8>,
}

impl ErImage {
    /// The class image in `taxonomy`'s ids (0 stays 0).
    pub fn labels(&self, taxonomy: Taxonomy) -> Vec<u8> {
        labels_of(&self.class, taxonomy)
    }
}

/// [`SimClass`] codes to `taxonomy` ids (0 stays 0).
pub fn labels_of(codes: &[u8], taxonomy: Taxonomy) -> Vec<u8> {
    let mut map = [0u8; 256];
    for c in SimClass::ALL {
        map[c as usize] = c.id(taxonomy);
    }
    codes.iter().map(|&c| map[c as usize]).collect()
}

/// Shading context for one frame.
struct Shader<'a> {
    look: &'a Look,
    lights: Vec<Vec3>,
    seed: u64,
    frame: i64,
}

impl<'a> Shader<'a> {
    /// The shader of a frame seen from body pose `pose` (the street lights near it), the
    /// camera origin, and the yaw's `[cos, sin]` that turn body rays into world rays.
    fn at(
        pose: &Pose,
        look: &'a Look,
        lights: &[Vec3],
        seed: u64,
        frame: u32,
    ) -> (Self, Vec3, [f32; 2]) {
        let origin = pose.position.as_vec3();
        let shader = Self {
            look,
            lights: nearby_lights(lights, origin),
            seed,
            frame: i64::from(frame),
        };
        (
            shader,
            origin,
            [pose.yaw.cos() as f32, pose.yaw.sin() as f32],
        )
    }
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

impl Shader<'_> {
    fn sky(&self, dir: Vec3) -> [f32; 3] {
        let up = dir.z.clamp(0.0, 1.0).sqrt();
        let (horizon, zenith) = match (self.look.time, self.look.weather) {
            (TimeOfDay::Day, Weather::Clear) => ([205.0, 222.0, 240.0], [80.0, 140.0, 225.0]),
            (TimeOfDay::Day, _) => ([190.0, 195.0, 200.0], [140.0, 145.0, 155.0]),
            (TimeOfDay::Dusk, _) => ([250.0, 165.0, 105.0], [70.0, 70.0, 125.0]),
            (TimeOfDay::Night, _) => ([24.0, 28.0, 45.0], [4.0, 5.0, 14.0]),
        };
        lerp3(horizon, zenith, up)
    }

    fn fog_colour(&self) -> [f32; 3] {
        match self.look.time {
            TimeOfDay::Day => [192.0, 196.0, 200.0],
            TimeOfDay::Dusk => [175.0, 145.0, 125.0],
            TimeOfDay::Night => [28.0, 28.0, 34.0],
        }
    }

    fn albedo(&self, hit: &SurfaceHit, snap: &Snapshot) -> [f32; 3] {
        let p = hit.point;
        let cell = |s: f32| {
            [
                (p.x * s).floor() as i64,
                (p.y * s).floor() as i64,
                (p.z * s).floor() as i64,
            ]
        };
        let [a, b, c] = cell(4.0);
        let grain = 0.92 + 0.16 * hash01(self.seed, &[a, b, c]) as f32;
        let shape_hash = |k: i64| hash01(self.seed ^ 0xabc, &[i64::from(hit.shape), k]);
        let base: [f32; 3] = match hit.class {
            SimClass::Road => {
                let on_line = snap.ground.roads.iter().any(|r| {
                    let (along, across) = if r.along_x { (p.x, p.y) } else { (p.y, p.x) };
                    (across - r.centre as f32).abs() < 0.08 && (along / 6.0).rem_euclid(1.0) < 0.5
                });
                if on_line {
                    [225.0, 225.0, 215.0]
                } else {
                    [78.0, 78.0, 84.0]
                }
            }
            SimClass::Sidewalk => {
                let tile =
                    ((p.x / 0.5).floor() as i64 + (p.y / 0.5).floor() as i64).rem_euclid(2) as f32;
                [
                    165.0 + 12.0 * tile,
                    160.0 + 12.0 * tile,
                    155.0 + 12.0 * tile,
                ]
            }
            SimClass::Terrain => [105.0, 140.0, 70.0],
            SimClass::Vegetation => {
                if hit.normal.z.abs() < 1e-3 && p.z < 3.2 {
                    // Trunks (vertical cylinder sides) and crowns share the class.
                    [95.0, 75.0, 50.0]
                } else {
                    [60.0, 118.0, 42.0]
                }
            }
            SimClass::Building => {
                let palette = [
                    [150.0, 140.0, 130.0],
                    [185.0, 175.0, 160.0],
                    [120.0, 110.0, 115.0],
                    [170.0, 120.0, 95.0],
                ];
                let wall = palette[(shape_hash(2) * 4.0) as usize % 4];
                let along = if hit.normal.x.abs() > hit.normal.y.abs() {
                    p.y
                } else {
                    p.x
                };
                let in_window = hit.normal.z.abs() < 0.5
                    && (along / 3.0).rem_euclid(1.0) > 0.3
                    && (along / 3.0).rem_euclid(1.0) < 0.7
                    && (p.z / 3.0).rem_euclid(1.0) > 0.35
                    && (p.z / 3.0).rem_euclid(1.0) < 0.75;
                if in_window {
                    let lit = self.look.time == TimeOfDay::Night
                        && hash01(
                            self.seed,
                            &[
                                (along / 3.0).floor() as i64,
                                (p.z / 3.0).floor() as i64,
                                i64::from(hit.shape),
                            ],
                        ) < 0.4;
                    if lit {
                        [255.0 * 4.0, 215.0 * 4.0, 140.0 * 4.0]
                    } else {
                        [45.0, 55.0, 68.0]
                    }
                } else {
                    wall
                }
            }
            SimClass::Car | SimClass::Truck => {
                let palette = [
                    [180.0, 20.0, 20.0],
                    [30.0, 60.0, 160.0],
                    [220.0, 220.0, 225.0],
                    [30.0, 30.0, 30.0],
                    [140.0, 140.0, 150.0],
                ];
                palette[(hash01(self.seed ^ 0xca5, &[i64::from(hit.actor)]) * 5.0) as usize % 5]
            }
            SimClass::Bus => [215.0, 180.0, 40.0],
            SimClass::TwoWheeler => [150.0, 30.0, 35.0],
            SimClass::Person => {
                let palette = [
                    [60.0, 60.0, 140.0],
                    [140.0, 40.0, 40.0],
                    [40.0, 40.0, 40.0],
                    [200.0, 170.0, 140.0],
                ];
                palette[(hash01(self.seed, &[i64::from(hit.actor)]) * 4.0) as usize % 4]
            }
            SimClass::Pole => [118.0, 118.0, 124.0],
        };
        base.map(|v| v * grain / 255.0)
    }

    fn shade(&self, snap: &Snapshot, ray: &Ray, hit: Option<&SurfaceHit>) -> [u8; 3] {
        let look = self.look;
        let mut colour = match hit {
            None => self.sky(ray.dir),
            Some(h) => {
                let albedo = self.albedo(h, snap);
                let (ambient, sun, sun_colour, sun_dir) = match look.time {
                    TimeOfDay::Day => (0.45, 0.75, [1.0, 0.98, 0.92], Vec3::new(0.3, 0.45, 0.84)),
                    TimeOfDay::Dusk => (0.28, 0.65, [1.0, 0.7, 0.45], Vec3::new(0.85, 0.35, 0.2)),
                    TimeOfDay::Night => (0.05, 0.0, [0.0; 3], Vec3::Z),
                };
                let overcast = if look.weather == Weather::Clear {
                    1.0
                } else {
                    0.55
                };
                let diffuse = sun * overcast * h.normal.dot(sun_dir.normalize()).max(0.0);
                let sky_light = ambient * (0.75 + 0.25 * h.normal.z);
                let mut light = [0.0f32; 3];
                for ch in 0..3 {
                    light[ch] = sky_light + diffuse * sun_colour[ch];
                }
                if look.time != TimeOfDay::Day {
                    for l in &self.lights {
                        let to = *l - h.point;
                        let d2 = to.length_squared();
                        if d2 < 900.0 {
                            let cos = h.normal.dot(to / d2.sqrt()).max(0.0);
                            let e = 14.0 * cos / (d2 + 1.0);
                            light[0] += e;
                            light[1] += 0.85 * e;
                            light[2] += 0.6 * e;
                        }
                    }
                }
                let wet = if look.weather == Weather::Rain {
                    1.0 - 0.3 * look.rain_intensity as f32
                } else {
                    1.0
                };
                [0, 1, 2].map(|ch| 255.0 * albedo[ch] * light[ch] * wet)
            }
        };
        if look.fog_density > 0.0 {
            let range = hit.map_or(MAX_RANGE, |h| h.t);
            let f = (-(look.fog_density as f32) * range).exp();
            colour = lerp3(self.fog_colour(), colour, f);
        }
        if look.weather == Weather::Rain {
            let az = ray.dir.y.atan2(ray.dir.x);
            let el = ray.dir.z.asin();
            let key = [
                (az * 500.0).floor() as i64,
                (el * 45.0).floor() as i64,
                self.frame,
            ];
            if hash01(self.seed ^ 0x7a11, &key) < 0.03 * look.rain_intensity {
                colour = colour.map(|v| v * 0.6 + 90.0);
            }
        }
        colour.map(|v| v.clamp(0.0, 255.0).round() as u8)
    }
}

/// A world ray from the body pose and a grid-frame direction (yaw only: the world of the
/// simulator keeps the body level).
#[inline]
fn world_ray(origin: Vec3, cos: f32, sin: f32, d: Vec3) -> Ray {
    Ray {
        origin,
        dir: Vec3::new(cos * d.x - sin * d.y, sin * d.x + cos * d.y, d.z),
    }
}

/// Street lights that can matter for a frame: within 40 m of the camera.
fn nearby_lights(lights: &[Vec3], at: Vec3) -> Vec<Vec3> {
    lights
        .iter()
        .copied()
        .filter(|l| (*l - at).length_squared() < 1600.0)
        .collect()
}

impl ErCamera {
    /// Precomputes the pixel directions of `er` (pixel centres `(c + 0.5, r + 0.5)`).
    pub fn new(er: Equirect) -> Self {
        let (w, h) = (er.width(), er.height());
        let mut dirs = Vec::with_capacity(w as usize * h as usize);
        for r in 0..h {
            for c in 0..w {
                dirs.push(er.direction(Equirect::pixel_centre(c, r)).as_vec3());
            }
        }
        Self { er, dirs }
    }

    /// The image geometry.
    pub fn equirect(&self) -> &Equirect {
        &self.er
    }

    /// Renders RGB, range and class from the body pose `pose` at frame `frame` (the frame
    /// only varies rain streaks). `lights` are the world's street lights, `seed` its seed.
    pub fn render(
        &self,
        snap: &Snapshot,
        pose: &Pose,
        look: &Look,
        lights: &[Vec3],
        seed: u64,
        frame: u32,
    ) -> ErImage {
        let (w, h) = (self.er.width() as usize, self.er.height() as usize);
        let (shader, origin, [c, s]) = Shader::at(pose, look, lights, seed, frame);
        let mut px = vec![Pixel::default(); w * h];
        par_chunks(&mut px, w, |first_row, chunk| {
            let first = first_row * w;
            for (k, out) in chunk.iter_mut().enumerate() {
                let ray = world_ray(origin, c, s, self.dirs[first + k]);
                let hit = snap.trace(&ray, MAX_RANGE);
                *out = Pixel {
                    rgb: shader.shade(snap, &ray, hit.as_ref()),
                    class: hit.map_or(0, |h| h.class as u8),
                    depth: hit.map_or(0.0, |h| h.t),
                };
            }
        });
        ErImage {
            width: w as u32,
            height: h as u32,
            rgb: px.iter().flat_map(|p| p.rgb).collect(),
            depth: px.iter().map(|p| p.depth).collect(),
            class: px.iter().map(|p| p.class).collect(),
        }
    }
}

/// One ER pixel while rendering.
#[derive(Clone, Copy, Debug, Default)]
struct Pixel {
    rgb: [u8; 3],
    class: u8,
    depth: f32,
}

/// Renders the raw PAL annulus (RGB8, `height x width x 3`) seen from body pose `pose`:
/// every annulus pixel shades the world along its `SyntheticPal::ray`; outside stays black.
pub fn render_pal(
    snap: &Snapshot,
    pal: &SyntheticPal,
    pose: &Pose,
    look: &Look,
    lights: &[Vec3],
    seed: u64,
    frame: u32,
) -> Vec<u8> {
    let (shader, origin, [c, s]) = Shader::at(pose, look, lights, seed, frame);
    pal.render_rgb8(|dir| {
        let ray = world_ray(origin, c, s, dir.as_vec3().normalize());
        let hit = snap.trace(&ray, MAX_RANGE);
        shader.shade(snap, &ray, hit.as_ref())
    })
}

/// A Livox-Mid-360-like LiDAR: `points` rays a scan over 360 deg of azimuth and the
/// elevation band `elevation` (radians, sensor frame), in a non-repetitive low-discrepancy
/// pattern (the R2 sequence of Roberts 2018, continued from scan to scan so no two scans
/// repeat); returns between `min_range` and `max_range`; Gaussian range noise `noise_sigma`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LidarConfig {
    /// Rays per scan.
    pub points: usize,
    /// Elevation band `[low, high]`, radians, sensor frame.
    pub elevation: [f64; 2],
    /// Nearest return, metres.
    pub min_range: f64,
    /// Farthest return, metres.
    pub max_range: f64,
    /// Range noise standard deviation, metres.
    pub noise_sigma: f64,
    /// `T_body<-lidar`: the sensor's mount on the body (camera-centred grid frame).
    pub mount: glam::DAffine3,
}

impl Default for LidarConfig {
    /// 20 000 rays (200k points/s at 10 Hz), -7..+52 deg, 0.1..40 m, 1 cm noise; mounted
    /// upside down 0.15 m above the camera, so it covers -52..+7 deg around the body.
    fn default() -> Self {
        Self {
            points: 20_000,
            elevation: [(-7f64).to_radians(), 52f64.to_radians()],
            min_range: 0.1,
            max_range: 40.0,
            noise_sigma: 0.01,
            mount: glam::DAffine3::from_mat3_translation(
                DMat3::from_rotation_x(core::f64::consts::PI),
                glam::DVec3::new(0.0, 0.0, 0.15),
            ),
        }
    }
}

/// One LiDAR return.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LidarPoint {
    /// Position in the sensor frame, metres.
    pub position: Vec3,
    /// Measured range, metres.
    pub range: f32,
    /// Intensity (0..255, reflectivity x incidence cosine, falling with range).
    pub intensity: f32,
    /// [`SimClass`] code of the surface hit.
    pub class: u8,
}

/// Scan number `scan` from body pose `pose` (deterministic for the world `seed`).
pub fn lidar_scan(
    snap: &Snapshot,
    pose: &Pose,
    cfg: &LidarConfig,
    seed: u64,
    scan: u64,
) -> Vec<LidarPoint> {
    const A1: f64 = 0.754_877_666_246_692_7;
    const A2: f64 = 0.569_840_290_998_053_2;
    let to_world = pose.affine() * cfg.mount;
    let origin = to_world.transform_point3(glam::DVec3::ZERO).as_vec3();
    let rot = to_world.matrix3;
    let (s_lo, s_hi) = (cfg.elevation[0].sin(), cfg.elevation[1].sin());
    let mut slots = vec![None; cfg.points];
    par_chunks(&mut slots, 1, |first, chunk| {
        for (k, slot) in chunk.iter_mut().enumerate() {
            let g = scan
                .wrapping_mul(cfg.points as u64)
                .wrapping_add((first + k) as u64);
            let u = (0.5 + g as f64 * A1).fract();
            let v = (0.5 + g as f64 * A2).fract();
            let az = core::f64::consts::TAU * u;
            let el = (s_lo + (s_hi - s_lo) * v).asin();
            let local = glam::DVec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let ray = Ray {
                origin,
                dir: (rot * local).as_vec3().normalize(),
            };
            let Some(hit) = snap.trace(&ray, cfg.max_range as f32) else {
                continue;
            };
            if f64::from(hit.t) < cfg.min_range {
                continue;
            }
            let (h1, h2) = (
                hash01(seed ^ 0x11da, &[g as i64, 1]),
                hash01(seed ^ 0x11da, &[g as i64, 2]),
            );
            let gauss = (-2.0 * (1.0 - h1).ln()).sqrt() * (core::f64::consts::TAU * h2).cos();
            let range = (f64::from(hit.t) + cfg.noise_sigma * gauss).max(cfg.min_range);
            let reflect = match hit.class {
                SimClass::Road => 0.25,
                SimClass::Sidewalk => 0.45,
                SimClass::Terrain | SimClass::Vegetation => 0.55,
                SimClass::Building => 0.6,
                SimClass::Pole => 0.7,
                _ => 0.5,
            };
            let cos = (-ray.dir.dot(hit.normal)).clamp(0.05, 1.0);
            *slot = Some(LidarPoint {
                position: (local * range).as_vec3(),
                range: range as f32,
                intensity: 255.0 * reflect * cos / (1.0 + range as f32 / 25.0),
                class: hit.class as u8,
            });
        }
    });
    slots.into_iter().flatten().collect()
}

/// The simulated segmentation confidence `Q_t` (Eq. 3) of a class image `codes`
/// (`width x height`, [`SimClass`] codes, wrapping horizontally when `wrap`): 0.95 inside
/// regions, 0.55 on class boundaries (a 4-neighbour of another class), times 0.85 at night
/// and 0.9 in fog or rain, with a deterministic jitter of +-0.04; 0 where there is no class.
pub fn confidence_map(
    codes: &[u8],
    width: usize,
    height: usize,
    wrap: bool,
    look: &Look,
    seed: u64,
    frame: u32,
) -> Vec<f32> {
    let mut q = vec![0f32; codes.len()];
    let scale = match look.time {
        TimeOfDay::Night => 0.85,
        _ => 1.0,
    } * if look.weather == Weather::Clear {
        1.0
    } else {
        0.9
    };
    for r in 0..height {
        for c in 0..width {
            let n = r * width + c;
            let me = codes[n];
            if me == 0 {
                continue;
            }
            let left = if c > 0 {
                Some(n - 1)
            } else if wrap {
                Some(n + width - 1)
            } else {
                None
            };
            let right = if c + 1 < width {
                Some(n + 1)
            } else if wrap {
                Some(n + 1 - width)
            } else {
                None
            };
            let up = (r > 0).then(|| n - width);
            let down = (r + 1 < height).then_some(n + width);
            let edge = [left, right, up, down]
                .into_iter()
                .flatten()
                .any(|m| codes[m] != me);
            let base = if edge { 0.55 } else { 0.95 };
            let jitter = 0.08 * (hash01(seed ^ 0xc0f, &[n as i64, i64::from(frame)]) - 0.5);
            q[n] = ((base * scale + jitter) as f32).clamp(0.0, 1.0);
        }
    }
    q
}

/// The continuous ER pixel of a grid-frame direction rounded to a pixel index
/// `(col, row)`, `None` outside the band.
pub fn er_pixel_index(er: &Equirect, dir: glam::DVec3) -> Option<(usize, usize)> {
    let uv: DVec2 = er.pixel(dir)?;
    let col = (uv.x.floor() as i64).clamp(0, i64::from(er.width()) - 1);
    let row = (uv.y.floor() as i64).clamp(0, i64::from(er.height()) - 1);
    Some((col as usize, row as usize))
}
