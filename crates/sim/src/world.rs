//! The procedural world: ground regions, static objects, actors with trajectories, the ego
//! path with its gait bob (Eq. 10) and the look (lighting and weather), all from one seed.
//!
//! World frame: right-handed, X east, Y north, Z up, metres, ground at `z = 0`. The ego walks
//! the sidewalk on the right (-Y side) of a main road that runs along X. A body pose (the
//! camera centre with X forward, Y left, Z up, i.e. the grid frame) is a
//! [`Pose`]: position and yaw.

use glam::{DAffine3, DMat3, DVec3, Vec2, Vec3};

use crate::bvh::{Bvh, Hit};
use crate::class::SimClass;
use crate::geom::{Ray, Shape, rotate};
use crate::rng::Rng;

/// A body pose in the world: position and yaw about +Z (0 = facing +X, counter-clockwise).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position, world metres.
    pub position: DVec3,
    /// Heading, radians.
    pub yaw: f64,
}

impl Pose {
    /// `T_world<-body` as an SE(3) transform.
    pub fn affine(&self) -> DAffine3 {
        DAffine3::from_mat3_translation(DMat3::from_rotation_z(self.yaw), self.position)
    }
}

/// The Y flip `F_y = diag(1, -1, 1)` between the left-handed camera frame of Eq. 11-12
/// (X forward, Y right, Z up) and the grid frame (Eq. 13).
pub fn flip_y() -> DAffine3 {
    DAffine3::from_mat3(DMat3::from_diagonal(DVec3::new(1.0, -1.0, 1.0)))
}

/// Time of day.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeOfDay {
    /// High sun, bright sky.
    Day,
    /// Low warm sun.
    Dusk,
    /// Dark sky, street lights.
    Night,
}

/// Weather.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Weather {
    /// Clear air.
    Clear,
    /// Exponential fog.
    Fog,
    /// Overcast with rain streaks and wet, darker surfaces.
    Rain,
}

impl TimeOfDay {
    /// Every time of day, in quota-table order.
    pub const ALL: [TimeOfDay; 3] = [Self::Day, Self::Dusk, Self::Night];

    /// Lower-case name (`day`, `dusk`, `night`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Day => "day",
            Self::Dusk => "dusk",
            Self::Night => "night",
        }
    }
}

impl Weather {
    /// Every weather, in quota-table order.
    pub const ALL: [Weather; 3] = [Self::Clear, Self::Fog, Self::Rain];

    /// Lower-case name (`clear`, `fog`, `rain`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Clear => "clear",
            Self::Fog => "fog",
            Self::Rain => "rain",
        }
    }
}

/// Lighting and weather of a sequence; only the RGB images depend on it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Look {
    /// Time of day.
    pub time: TimeOfDay,
    /// Weather.
    pub weather: Weather,
    /// Fog extinction coefficient (1/m): RGB is blended to the fog colour by `exp(-k r)`.
    pub fog_density: f64,
    /// Rain intensity in `[0, 1]` (streak density and darkening).
    pub rain_intensity: f64,
}

/// The times of day and weathers a sampled [`Look`] may take (e.g. H3O's Homo / Heter
/// protocol: day and dusk in clear weather for training, night, fog and rain held out). The
/// draw follows the preset's quotas over the allowed values, renormalised. Allowed values
/// without a quota are drawn only when no allowed value has one (fog or rain alone for QuadOcc,
/// recorded in clear weather only), then with equal weights; a single candidate is taken
/// without a draw. [`LookChoices::ALL`] is the unrestricted quota draw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LookChoices {
    times: [bool; 3],
    weathers: [bool; 3],
}

impl LookChoices {
    /// Every time of day and weather: the preset's quotas unchanged.
    pub const ALL: LookChoices = LookChoices {
        times: [true; 3],
        weathers: [true; 3],
    };

    /// Only `times` and `weathers` (repeats allowed); `None` if either list is empty.
    pub fn new(times: &[TimeOfDay], weathers: &[Weather]) -> Option<Self> {
        if times.is_empty() || weathers.is_empty() {
            return None;
        }
        let mut choices = LookChoices {
            times: [false; 3],
            weathers: [false; 3],
        };
        for &t in times {
            choices.times[t as usize] = true;
        }
        for &w in weathers {
            choices.weathers[w as usize] = true;
        }
        Some(choices)
    }

    /// Whether time of day `t` may be drawn.
    pub fn allows_time(&self, t: TimeOfDay) -> bool {
        self.times[t as usize]
    }

    /// Whether weather `w` may be drawn.
    pub fn allows_weather(&self, w: Weather) -> bool {
        self.weathers[w as usize]
    }
}

/// The speed-dependent gait bob of supplementary Eq. 10:
/// `z(t) = z0 + A(v(t)) sin(2 pi f(v(t)) t + phi)`, with `A(v)` and `f(v)` linear in `v`
/// between `[a_min, a_max]` and `[f_min, f_max]` as `v` goes from `v_min` to `v_max`
/// (clamped outside). A robot standing still (`v = 0`) does not bob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaitBob {
    /// Camera height `z0` above the ground, metres.
    pub z0: f64,
    /// Amplitude range, metres.
    pub amplitude: [f64; 2],
    /// Frequency range, Hz.
    pub frequency: [f64; 2],
    /// Speed range over which both interpolate, m/s.
    pub speed: [f64; 2],
    /// Phase `phi`, radians.
    pub phase: f64,
}

impl GaitBob {
    /// `A(v)` and `f(v)`.
    pub fn amplitude_frequency(&self, v: f64) -> (f64, f64) {
        if v <= 0.0 {
            return (0.0, 0.0);
        }
        let span = self.speed[1] - self.speed[0];
        let s = if span > 0.0 {
            ((v - self.speed[0]) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let lerp = |r: [f64; 2]| r[0] + (r[1] - r[0]) * s;
        (lerp(self.amplitude), lerp(self.frequency))
    }

    /// Camera height `z(t)` at time `t` (s) and speed `v` (m/s), Eq. 10.
    pub fn height(&self, t: f64, v: f64) -> f64 {
        let (a, f) = self.amplitude_frequency(v);
        self.z0 + a * (core::f64::consts::TAU * f * t + self.phase).sin()
    }
}

/// The ego path: along +X at lateral offset `lane_y` with a gentle sinusoidal weave, speed
/// `v(t) = v_mean (1 + v_var sin(2 pi t / period + phase))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ego {
    /// Lateral position of the path, metres.
    pub lane_y: f64,
    /// Weave amplitude, metres.
    pub weave: f64,
    /// Weave wavelength, metres.
    pub weave_length: f64,
    /// Mean forward speed, m/s (0 = standing).
    pub v_mean: f64,
    /// Relative speed variation.
    pub v_var: f64,
    /// Period of the speed variation, s.
    pub v_period: f64,
    /// Phase of the speed variation, radians.
    pub v_phase: f64,
    /// The gait bob (Eq. 10).
    pub bob: GaitBob,
}

impl Ego {
    /// Distance along X travelled at time `t` (the integral of `v_x`).
    fn x(&self, t: f64) -> f64 {
        let w = core::f64::consts::TAU / self.v_period;
        self.v_mean * (t + self.v_var / w * (self.v_phase.cos() - (w * t + self.v_phase).cos()))
    }

    /// Body pose (camera centre, grid-frame axes) and path speed at time `t`.
    pub fn state(&self, t: f64) -> (Pose, f64) {
        let w = core::f64::consts::TAU / self.v_period;
        let vx = self.v_mean * (1.0 + self.v_var * (w * t + self.v_phase).sin());
        let x = self.x(t);
        let k = core::f64::consts::TAU / self.weave_length;
        let y = self.lane_y + self.weave * (k * x).sin();
        let slope = self.weave * k * (k * x).cos();
        let speed = vx * (1.0 + slope * slope).sqrt();
        let z = self.bob.height(t, speed);
        (
            Pose {
                position: DVec3::new(x, y, z),
                yaw: slope.atan(),
            },
            speed,
        )
    }
}

/// How an actor moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Motion {
    /// Standing still at `(x, y)` with heading `yaw`.
    Parked {
        /// Ground position of the box centre.
        at: [f64; 2],
        /// Heading.
        yaw: f64,
    },
    /// Straight line at constant speed along the heading.
    Linear {
        /// Ground position at `t = 0`.
        start: [f64; 2],
        /// Heading.
        yaw: f64,
        /// Speed, m/s.
        speed: f64,
    },
}

/// A vehicle or person: parts in its box frame (origin at the box centre, X along the
/// heading), an oriented box of half extents `half_extent` holding every part, a class and
/// a trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct Actor {
    /// Stable id within the world.
    pub id: u32,
    /// Class of every part.
    pub class: SimClass,
    /// Half extents of the OBB (CARLA's `extent`), metres.
    pub half_extent: DVec3,
    /// Parts in the box frame.
    pub parts: Vec<Shape>,
    /// Trajectory.
    pub motion: Motion,
}

impl Actor {
    /// `T_world<-box` at time `t`: the box centre stands `half_extent.z` above the ground.
    pub fn pose(&self, t: f64) -> Pose {
        let (xy, yaw) = match self.motion {
            Motion::Parked { at, yaw } => (at, yaw),
            Motion::Linear { start, yaw, speed } => (
                [
                    start[0] + speed * t * yaw.cos(),
                    start[1] + speed * t * yaw.sin(),
                ],
                yaw,
            ),
        };
        Pose {
            position: DVec3::new(xy[0], xy[1], self.half_extent.z),
            yaw,
        }
    }

    /// Whether the actor moves.
    pub fn is_moving(&self) -> bool {
        matches!(self.motion, Motion::Linear { speed, .. } if speed != 0.0)
    }
}

/// A road: a strip of half width `half_width` along X (at `y = centre`) or along Y (at
/// `x = centre`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Road {
    /// Runs along X (`true`) or Y.
    pub along_x: bool,
    /// Lateral position of the centre line.
    pub centre: f64,
    /// Half width of the asphalt.
    pub half_width: f64,
}

/// The ground `z = 0`: road within a road's strip, sidewalk within `sidewalk` metres of it,
/// terrain elsewhere.
#[derive(Clone, Debug, PartialEq)]
pub struct Ground {
    /// The roads.
    pub roads: Vec<Road>,
    /// Sidewalk width, metres.
    pub sidewalk: f64,
}

impl Ground {
    /// Class of the ground at `(x, y)`.
    pub fn class_at(&self, x: f64, y: f64) -> SimClass {
        let d = self
            .roads
            .iter()
            .map(|r| (if r.along_x { y } else { x } - r.centre).abs() - r.half_width)
            .fold(f64::INFINITY, f64::min);
        if d <= 0.0 {
            SimClass::Road
        } else if d <= self.sidewalk {
            SimClass::Sidewalk
        } else {
            SimClass::Terrain
        }
    }
}

/// Which dataset a world is made for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// Human360Occ-like: head-height ER camera (1.4 m), weather and lighting quotas.
    H3o,
    /// QuadOcc-like: PAL + LiDAR on a quadruped (camera at 0.6 m), clear weather.
    QuadOcc,
}

impl Preset {
    /// Lower-case name (`h3o`, `quadocc`).
    pub fn name(self) -> &'static str {
        match self {
            Self::H3o => "h3o",
            Self::QuadOcc => "quadocc",
        }
    }
}

/// What to put in a world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneConfig {
    /// Dataset flavour (camera height, speeds, look quotas).
    pub preset: Preset,
    /// Seconds of walking the world must cover.
    pub duration_s: f64,
    /// Vehicles and people that move.
    pub moving_actors: bool,
    /// Parked vehicles and standing people.
    pub parked_actors: bool,
    /// A fixed look instead of the sampled one.
    pub look: Option<Look>,
    /// What the sampled look may be (ignored with a fixed `look`).
    pub look_choices: LookChoices,
}

impl SceneConfig {
    /// Everything on, the look sampled from the preset's quotas.
    pub fn new(preset: Preset, duration_s: f64) -> Self {
        Self {
            preset,
            duration_s,
            moving_actors: true,
            parked_actors: true,
            look: None,
            look_choices: LookChoices::ALL,
        }
    }
}

/// A static shape with its class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StaticShape {
    /// The shape, world coordinates.
    pub shape: Shape,
    /// Its class.
    pub class: SimClass,
}

/// A generated world.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// The seed it was generated from.
    pub seed: u64,
    /// Layout style `0..16` (the "map id").
    pub scene_id: u32,
    /// The ground regions.
    pub ground: Ground,
    /// Buildings, vegetation, poles.
    pub statics: Vec<StaticShape>,
    /// Vehicles and people.
    pub actors: Vec<Actor>,
    /// The ego path.
    pub ego: Ego,
    /// Lighting and weather.
    pub look: Look,
    /// Street-light positions (pole lamp heads), world.
    pub lights: Vec<Vec3>,
}

/// Number of layout styles (the paper's 16 maps).
pub const SCENE_STYLES: u32 = 16;

fn pick<T: Copy>(rng: &mut Rng, options: &[(T, f64)]) -> T {
    let mut x = rng.next_f64() * options.iter().map(|o| o.1).sum::<f64>();
    for &(v, w) in options {
        if x < w {
            return v;
        }
        x -= w;
    }
    options[options.len() - 1].0
}

/// [`pick`] over the `quotas` whose value is `allowed` (at least one must be): those with a
/// positive quota, renormalised, or all allowed values with equal weights if none has one; a
/// single candidate is taken without a draw. With every value allowed and every quota positive
/// it is exactly `pick(rng, quotas)`.
fn pick_allowed<T: Copy>(rng: &mut Rng, quotas: &[(T, f64)], allowed: impl Fn(T) -> bool) -> T {
    let allowed: Vec<(T, f64)> = quotas.iter().copied().filter(|o| allowed(o.0)).collect();
    assert!(!allowed.is_empty(), "pick_allowed: nothing allowed");
    let positive: Vec<(T, f64)> = allowed.iter().copied().filter(|o| o.1 > 0.0).collect();
    let kept = if positive.is_empty() {
        allowed.iter().map(|o| (o.0, 1.0)).collect()
    } else {
        positive
    };
    if kept.len() == 1 {
        return kept[0].0;
    }
    pick(rng, &kept)
}

fn yaw_box(centre: Vec3, yaw: f32, half: Vec3) -> Shape {
    Shape::Box {
        centre,
        cos: yaw.cos(),
        sin: yaw.sin(),
        half,
    }
}

fn axis_box(centre: Vec3, half: Vec3) -> Shape {
    yaw_box(centre, 0.0, half)
}

fn ellipsoid(centre: Vec3, radii: Vec3) -> Shape {
    Shape::Ellipsoid {
        centre,
        cos: 1.0,
        sin: 0.0,
        radii,
    }
}

/// The parts and half extents of an actor of `class` (box frame, centre at the origin).
fn actor_body(class: SimClass, rng: &mut Rng) -> (Vec<Shape>, Vec3) {
    let wheel =
        |x: f32, y: f32, z: f32, r: f32, w: f32| ellipsoid(Vec3::new(x, y, z), Vec3::new(r, w, r));
    match class {
        SimClass::Car => {
            let h = Vec3::new(
                rng.range(2.0, 2.4) as f32,
                rng.range(0.85, 0.95) as f32,
                0.75,
            );
            let parts = vec![
                axis_box(Vec3::new(0.0, 0.0, -0.1), Vec3::new(h.x, h.y, 0.4)),
                axis_box(
                    Vec3::new(-0.2, 0.0, 0.45),
                    Vec3::new(0.55 * h.x, h.y - 0.08, 0.3),
                ),
                wheel(0.65 * h.x, h.y - 0.12, -0.42, 0.33, 0.12),
                wheel(0.65 * h.x, -(h.y - 0.12), -0.42, 0.33, 0.12),
                wheel(-0.65 * h.x, h.y - 0.12, -0.42, 0.33, 0.12),
                wheel(-0.65 * h.x, -(h.y - 0.12), -0.42, 0.33, 0.12),
            ];
            (parts, h)
        }
        SimClass::Truck => {
            let h = Vec3::new(3.5, 1.2, 1.6);
            let parts = vec![
                axis_box(Vec3::new(2.6, 0.0, -0.2), Vec3::new(0.9, 1.15, 1.0)),
                axis_box(Vec3::new(-0.9, 0.0, 0.25), Vec3::new(2.6, 1.2, 1.35)),
                wheel(2.4, 1.05, -1.12, 0.48, 0.14),
                wheel(2.4, -1.05, -1.12, 0.48, 0.14),
                wheel(-2.3, 1.05, -1.12, 0.48, 0.14),
                wheel(-2.3, -1.05, -1.12, 0.48, 0.14),
            ];
            (parts, h)
        }
        SimClass::Bus => {
            let h = Vec3::new(5.5, 1.25, 1.5);
            let parts = vec![
                axis_box(Vec3::new(0.0, 0.0, 0.2), Vec3::new(5.5, 1.25, 1.3)),
                wheel(3.8, 1.1, -1.02, 0.48, 0.14),
                wheel(3.8, -1.1, -1.02, 0.48, 0.14),
                wheel(-3.6, 1.1, -1.02, 0.48, 0.14),
                wheel(-3.6, -1.1, -1.02, 0.48, 0.14),
            ];
            (parts, h)
        }
        SimClass::TwoWheeler => {
            let h = Vec3::new(0.9, 0.35, 0.8);
            let parts = vec![
                axis_box(Vec3::new(0.0, 0.0, -0.3), Vec3::new(0.6, 0.08, 0.2)),
                wheel(0.55, 0.0, -0.47, 0.33, 0.05),
                wheel(-0.55, 0.0, -0.47, 0.33, 0.05),
                Shape::Cylinder {
                    axis: Vec2::ZERO,
                    z0: -0.2,
                    z1: 0.52,
                    radius: 0.2,
                },
                ellipsoid(Vec3::new(0.0, 0.0, 0.66), Vec3::splat(0.12)),
            ];
            (parts, h)
        }
        _ => {
            // A person: body cylinder and head, 1.6-1.9 m tall.
            let hz = rng.range(0.8, 0.95) as f32;
            let parts = vec![
                Shape::Cylinder {
                    axis: Vec2::ZERO,
                    z0: -hz,
                    z1: hz - 0.26,
                    radius: 0.2,
                },
                ellipsoid(Vec3::new(0.0, 0.0, hz - 0.13), Vec3::splat(0.12)),
            ];
            (parts, Vec3::new(0.3, 0.3, hz))
        }
    }
}

/// Places shape `s` (box frame) into the world by `(translation, yaw)`.
pub fn place(s: &Shape, t: Vec3, cos: f32, sin: f32) -> Shape {
    let compose = |c: f32, s2: f32| (cos * c - sin * s2, sin * c + cos * s2);
    match *s {
        Shape::Box {
            centre,
            cos: c,
            sin: s2,
            half,
        } => {
            let (c2, s3) = compose(c, s2);
            Shape::Box {
                centre: t + rotate(centre, cos, sin),
                cos: c2,
                sin: s3,
                half,
            }
        }
        Shape::Cylinder {
            axis,
            z0,
            z1,
            radius,
        } => {
            let a = t + rotate(axis.extend(0.0), cos, sin);
            Shape::Cylinder {
                axis: a.truncate(),
                z0: z0 + t.z,
                z1: z1 + t.z,
                radius,
            }
        }
        Shape::Ellipsoid {
            centre,
            cos: c,
            sin: s2,
            radii,
        } => {
            let (c2, s3) = compose(c, s2);
            Shape::Ellipsoid {
                centre: t + rotate(centre, cos, sin),
                cos: c2,
                sin: s3,
                radii,
            }
        }
    }
}

impl World {
    /// Generates the world of `seed` for `config`. Deterministic: the same seed and config
    /// give the same world.
    ///
    /// The random draws come in one fixed order, stage by stage: the scene style and the ego
    /// path; per side of the road (right, then left) the buildings, trees,
    /// hedges and street lights; the parked actors; the moving actors; the look.
    pub fn generate(seed: u64, config: &SceneConfig) -> World {
        let mut rng = Rng::new(seed);
        let scene_id = rng.below(u64::from(SCENE_STYLES)) as u32;
        let (street, ego) = Street::draw(scene_id, &mut rng, config);
        let mut statics = Vec::new();
        let mut lights = Vec::new();
        for side in [-1.0f64, 1.0] {
            street.buildings(&mut rng, side, &mut statics);
            street.trees(&mut rng, side, &mut statics);
            street.hedges(&mut rng, side, &mut statics);
            street.lights(&mut rng, side, &mut statics, &mut lights);
        }
        let mut cast = Cast::default();
        if config.parked_actors {
            street.parked_actors(&mut rng, &mut cast);
        }
        if config.moving_actors {
            street.moving_actors(&mut rng, ego.lane_y, &mut cast);
        }
        let look = config.look.unwrap_or_else(|| draw_look(&mut rng, config));
        World {
            seed,
            scene_id,
            ground: street.ground,
            statics,
            actors: cast.actors,
            ego,
            look,
            lights,
        }
    }
}

/// The street every feature of a scene is placed along: the scene style's dimensions (metres),
/// the ground (roads, sidewalks) and the stretch of street `x_lo .. x_hi` the ego's walk needs.
struct Street {
    road_half: f64,
    sidewalk: f64,
    setback: f64,
    building_gap: f64,
    tree_spacing: f64,
    x_lo: f64,
    x_hi: f64,
    ground: Ground,
}

/// The actors of a scene, numbered from 1 as they are added.
#[derive(Default)]
struct Cast {
    actors: Vec<Actor>,
}

impl Cast {
    fn add(&mut self, class: SimClass, motion: Motion, rng: &mut Rng) {
        let (parts, half) = actor_body(class, rng);
        self.actors.push(Actor {
            id: self.actors.len() as u32 + 1,
            class,
            half_extent: half.as_dvec3(),
            parts,
            motion,
        });
    }
}

impl Street {
    /// The scene style (its own stream, seeded by the scene id) and the ego's path (drawn from
    /// `rng`), then the cross streets.
    fn draw(scene_id: u32, rng: &mut Rng, config: &SceneConfig) -> (Street, Ego) {
        let mut style = Rng::new(u64::from(scene_id) * 7919 + 17);
        let road_half = style.range(5.0, 6.5);
        let sidewalk = style.range(3.0, 4.5);
        let setback = style.range(1.0, 6.0);
        let building_gap = style.range(1.0, 8.0);
        let tree_spacing = style.range(5.0, 12.0);
        let cross_roads = style.below(3);

        let (z0, v_mean) = match config.preset {
            Preset::H3o => (1.4, rng.range(0.8, 1.5)),
            Preset::QuadOcc => (0.6, rng.range(0.5, 1.1)),
        };
        let ego = Ego {
            lane_y: -(road_half + 0.5 * sidewalk),
            weave: rng.range(0.0, 0.3),
            weave_length: rng.range(15.0, 30.0),
            v_mean,
            v_var: rng.range(0.0, 0.3),
            v_period: rng.range(8.0, 20.0),
            v_phase: rng.range(0.0, core::f64::consts::TAU),
            bob: GaitBob {
                z0,
                amplitude: [0.01, 0.04],
                frequency: [1.4, 2.4],
                speed: [0.5, 2.0],
                phase: rng.range(0.0, core::f64::consts::TAU),
            },
        };
        let length = ego.state(config.duration_s.max(0.0)).0.position.x;

        let mut roads = vec![Road {
            along_x: true,
            centre: 0.0,
            half_width: road_half,
        }];
        let mut last_cross = f64::NEG_INFINITY;
        for _ in 0..cross_roads {
            // Cross streets at least 15 m from the start and 45 m from each other.
            let x = last_cross.max(-60.0) + style.range(45.0, 90.0);
            last_cross = x;
            if x.abs() < 15.0 {
                continue;
            }
            roads.push(Road {
                along_x: false,
                centre: x,
                half_width: style.range(3.5, 5.0),
            });
        }
        let street = Street {
            road_half,
            sidewalk,
            setback,
            building_gap,
            tree_spacing,
            x_lo: -70.0,
            x_hi: length + 70.0,
            ground: Ground { roads, sidewalk },
        };
        (street, ego)
    }

    /// The outer edge of the sidewalks (distance from the road centre line).
    fn curb(&self) -> f64 {
        self.road_half + self.sidewalk
    }

    /// Whether `x` is within `margin` of a cross street (its road and sidewalks).
    fn near_cross(&self, x: f64, margin: f64) -> bool {
        self.ground.roads[1..]
            .iter()
            .any(|r| (x - r.centre).abs() < r.half_width + self.sidewalk + margin)
    }

    /// Buildings behind the terrain strip of one side (`side` = -1 right, +1 left).
    fn buildings(&self, rng: &mut Rng, side: f64, statics: &mut Vec<StaticShape>) {
        let mut x = self.x_lo + rng.range(0.0, 8.0);
        while x < self.x_hi {
            let len = rng.range(8.0, 22.0);
            let depth = rng.range(8.0, 15.0);
            let height = rng.range(6.0, 25.0);
            let cx = x + 0.5 * len;
            if !self.near_cross(cx, 0.5 * len + 1.0) {
                let near = self.curb() + self.setback + rng.range(0.0, 1.5);
                statics.push(StaticShape {
                    shape: axis_box(
                        Vec3::new(
                            cx as f32,
                            (side * (near + 0.5 * depth)) as f32,
                            (0.5 * height) as f32,
                        ),
                        Vec3::new(
                            (0.5 * len) as f32,
                            (0.5 * depth) as f32,
                            (0.5 * height) as f32,
                        ),
                    ),
                    class: SimClass::Building,
                });
            }
            x += len + self.building_gap * rng.range(0.5, 1.5);
        }
    }

    /// Trees (trunk and crown) in the terrain strip, when it is wide enough.
    fn trees(&self, rng: &mut Rng, side: f64, statics: &mut Vec<StaticShape>) {
        if self.setback < 2.5 {
            return;
        }
        let y = side * (self.curb() + 0.5 * self.setback);
        let mut x = self.x_lo + rng.range(0.0, self.tree_spacing);
        while x < self.x_hi {
            if !self.near_cross(x, 2.0) {
                let trunk_h = rng.range(1.8, 3.0) as f32;
                let r = rng.range(0.15, 0.25) as f32;
                let crown = Vec3::new(
                    rng.range(1.2, (0.5 * self.setback).clamp(1.25, 2.2)) as f32,
                    0.0,
                    rng.range(1.2, 2.2) as f32,
                );
                let crown = Vec3::new(crown.x, crown.x, crown.z);
                statics.push(StaticShape {
                    shape: Shape::Cylinder {
                        axis: Vec2::new(x as f32, y as f32),
                        z0: 0.0,
                        z1: trunk_h + 0.5 * crown.z,
                        radius: r,
                    },
                    class: SimClass::Vegetation,
                });
                statics.push(StaticShape {
                    shape: ellipsoid(Vec3::new(x as f32, y as f32, trunk_h + crown.z), crown),
                    class: SimClass::Vegetation,
                });
            }
            x += self.tree_spacing * rng.range(0.7, 1.3);
        }
    }

    /// Hedges along the building side of the terrain strip.
    fn hedges(&self, rng: &mut Rng, side: f64, statics: &mut Vec<StaticShape>) {
        if self.setback < 1.5 {
            return;
        }
        let mut x = self.x_lo + rng.range(0.0, 15.0);
        while x < self.x_hi {
            let len = rng.range(3.0, 10.0);
            let cx = x + 0.5 * len;
            if !self.near_cross(cx, 0.5 * len + 1.0) && rng.chance(0.5) {
                let h = rng.range(0.6, 1.3);
                let depth = rng.range(0.6, 1.2).min(self.setback - 0.5);
                let y = side * (self.curb() + self.setback - 0.5 * depth - 0.1);
                statics.push(StaticShape {
                    shape: axis_box(
                        Vec3::new(cx as f32, y as f32, (0.5 * h) as f32),
                        Vec3::new((0.5 * len) as f32, (0.5 * depth) as f32, (0.5 * h) as f32),
                    ),
                    class: SimClass::Vegetation,
                });
            }
            x += len + rng.range(2.0, 12.0);
        }
    }

    /// Street-light poles at the road edge of the sidewalk, arm over the road; the lamps go to
    /// `lights`.
    fn lights(
        &self,
        rng: &mut Rng,
        side: f64,
        statics: &mut Vec<StaticShape>,
        lights: &mut Vec<Vec3>,
    ) {
        let y = side * (self.road_half + 0.4);
        let mut x = self.x_lo + rng.range(0.0, 20.0);
        while x < self.x_hi {
            if !self.near_cross(x, 1.0) {
                let h = rng.range(5.0, 7.5) as f32;
                statics.push(StaticShape {
                    shape: Shape::Cylinder {
                        axis: Vec2::new(x as f32, y as f32),
                        z0: 0.0,
                        z1: h,
                        radius: rng.range(0.08, 0.13) as f32,
                    },
                    class: SimClass::Pole,
                });
                let arm_y = (y - side * 0.9) as f32;
                statics.push(StaticShape {
                    shape: axis_box(
                        Vec3::new(x as f32, arm_y, h - 0.1),
                        Vec3::new(0.06, 0.9, 0.06),
                    ),
                    class: SimClass::Pole,
                });
                lights.push(Vec3::new(x as f32, (y - side * 1.7) as f32, h - 0.3));
            }
            x += rng.range(18.0, 32.0);
        }
    }

    /// Vehicles parked along both curbs, then people standing on the far sidewalk.
    fn parked_actors(&self, rng: &mut Rng, cast: &mut Cast) {
        for side in [-1.0f64, 1.0] {
            let mut x = self.x_lo + rng.range(0.0, 10.0);
            while x < self.x_hi {
                if !self.near_cross(x, 3.0) && rng.chance(0.55) {
                    let class = pick(
                        rng,
                        &[
                            (SimClass::Car, 0.8),
                            (SimClass::Truck, 0.1),
                            (SimClass::TwoWheeler, 0.1),
                        ],
                    );
                    let yaw = if side > 0.0 {
                        core::f64::consts::PI
                    } else {
                        0.0
                    };
                    let at = [x, side * (self.road_half - 1.2)];
                    cast.add(class, Motion::Parked { at, yaw }, rng);
                }
                x += rng.range(7.0, 12.0);
            }
        }
        for _ in 0..rng.below(4) {
            let at = [
                rng.range(self.x_lo + 20.0, self.x_hi - 20.0),
                self.road_half + 0.5 * self.sidewalk + rng.range(-0.8, 0.8),
            ];
            let yaw = rng.range(0.0, core::f64::consts::TAU);
            cast.add(SimClass::Person, Motion::Parked { at, yaw }, rng);
        }
    }

    /// Traffic in two lanes (one speed per lane, so vehicles never overlap), then pedestrians on
    /// the outer half of the ego's sidewalk (`ego_lane_y`) and anywhere on the far one.
    fn moving_actors(&self, rng: &mut Rng, ego_lane_y: f64, cast: &mut Cast) {
        for (dir, lane_y) in [(1.0f64, -1.7), (-1.0, 1.7)] {
            let speed = rng.range(3.0, 9.0);
            let yaw = if dir > 0.0 {
                0.0
            } else {
                core::f64::consts::PI
            };
            let mut x = self.x_lo - 40.0 + rng.range(0.0, 20.0);
            while x < self.x_hi + 40.0 {
                if rng.chance(0.6) {
                    let class = pick(
                        rng,
                        &[
                            (SimClass::Car, 0.6),
                            (SimClass::Truck, 0.12),
                            (SimClass::Bus, 0.1),
                            (SimClass::TwoWheeler, 0.18),
                        ],
                    );
                    let start = [x, lane_y];
                    cast.add(class, Motion::Linear { start, yaw, speed }, rng);
                }
                x += rng.range(18.0, 35.0);
            }
        }
        for k in 0..(4 + rng.below(5)) {
            let far = k % 2 == 1;
            let y = if far {
                self.road_half + 0.5 * self.sidewalk + rng.range(-0.8, 0.8)
            } else {
                ego_lane_y - 1.0 - rng.range(0.0, (0.5 * self.sidewalk - 1.35).max(0.0))
            };
            let yaw = if rng.chance(0.5) {
                0.0
            } else {
                core::f64::consts::PI
            };
            let start = [rng.range(self.x_lo + 20.0, self.x_hi - 20.0), y];
            let speed = rng.range(0.8, 1.6);
            cast.add(SimClass::Person, Motion::Linear { start, yaw, speed }, rng);
        }
    }
}

/// The time of day and weather of the preset's shares (H3O: the paper's; QuadOcc: its
/// recordings, no fog or rain), among those `config.look_choices` allows, with fog density
/// and rain intensity.
fn draw_look(rng: &mut Rng, config: &SceneConfig) -> Look {
    let (times, weathers) = match config.preset {
        Preset::H3o => (
            [
                (TimeOfDay::Day, 56.9),
                (TimeOfDay::Dusk, 19.4),
                (TimeOfDay::Night, 23.8),
            ],
            [
                (Weather::Clear, 60.6),
                (Weather::Fog, 21.9),
                (Weather::Rain, 17.5),
            ],
        ),
        Preset::QuadOcc => (
            [
                (TimeOfDay::Day, 78.5),
                (TimeOfDay::Dusk, 12.1),
                (TimeOfDay::Night, 9.4),
            ],
            [
                (Weather::Clear, 100.0),
                (Weather::Fog, 0.0),
                (Weather::Rain, 0.0),
            ],
        ),
    };
    let choices = config.look_choices;
    let time = pick_allowed(rng, &times, |t| choices.allows_time(t));
    let weather = pick_allowed(rng, &weathers, |w| choices.allows_weather(w));
    Look {
        time,
        weather,
        fog_density: if weather == Weather::Fog {
            rng.range(0.02, 0.06)
        } else {
            0.0
        },
        rain_intensity: if weather == Weather::Rain {
            rng.range(0.3, 1.0)
        } else {
            0.0
        },
    }
}

impl World {
    /// Everything at time `t`: the shapes in world coordinates with a BVH.
    pub fn snapshot(&self, t: f64) -> Snapshot {
        let mut shapes: Vec<Shape> = self.statics.iter().map(|s| s.shape).collect();
        let mut tags: Vec<Tag> = self
            .statics
            .iter()
            .map(|s| Tag {
                class: s.class,
                actor: 0,
            })
            .collect();
        for actor in &self.actors {
            let pose = actor.pose(t);
            let (c, s) = (pose.yaw.cos() as f32, pose.yaw.sin() as f32);
            let at = pose.position.as_vec3();
            for part in &actor.parts {
                shapes.push(place(part, at, c, s));
                tags.push(Tag {
                    class: actor.class,
                    actor: actor.id,
                });
            }
        }
        let bvh = Bvh::build(&shapes);
        Snapshot {
            shapes,
            tags,
            bvh,
            ground: self.ground.clone(),
            time: t,
        }
    }
}

/// Class and actor id (0 = static) of a shape in a [`Snapshot`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tag {
    /// Semantic class.
    pub class: SimClass,
    /// Actor id, 0 for static shapes.
    pub actor: u32,
}

/// The world frozen at one time, ready for ray casting.
#[derive(Clone, Debug)]
pub struct Snapshot {
    /// Shapes, world coordinates.
    pub shapes: Vec<Shape>,
    /// Class and actor of each shape.
    pub tags: Vec<Tag>,
    bvh: Bvh,
    /// The ground.
    pub ground: Ground,
    /// The time, s.
    pub time: f64,
}

/// What a ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    /// Range along the ray, metres.
    pub t: f32,
    /// Hit point, world.
    pub point: Vec3,
    /// Outward unit normal.
    pub normal: Vec3,
    /// Class of the surface.
    pub class: SimClass,
    /// Actor id, 0 for static surfaces and the ground.
    pub actor: u32,
    /// Shape index, `u32::MAX` for the ground.
    pub shape: u32,
}

impl Snapshot {
    /// A snapshot of explicit shapes over a ground (hand-built test scenes).
    pub fn from_shapes(shapes: Vec<(Shape, SimClass)>, ground: Ground) -> Snapshot {
        let tags = shapes
            .iter()
            .map(|s| Tag {
                class: s.1,
                actor: 0,
            })
            .collect();
        let shapes: Vec<Shape> = shapes.into_iter().map(|s| s.0).collect();
        let bvh = Bvh::build(&shapes);
        Snapshot {
            shapes,
            tags,
            bvh,
            ground,
            time: 0.0,
        }
    }

    /// The nearest surface along `ray` closer than `t_max` (objects and the ground `z = 0`).
    #[inline]
    pub fn trace(&self, ray: &Ray, t_max: f32) -> Option<SurfaceHit> {
        let mut limit = t_max;
        let mut ground_t = None;
        if ray.dir.z < 0.0 && ray.origin.z > 0.0 {
            let t = -ray.origin.z / ray.dir.z;
            if t < limit {
                limit = t;
                ground_t = Some(t);
            }
        }
        let hit: Option<Hit> = self.bvh.nearest(&self.shapes, ray, limit);
        if let Some(h) = hit {
            let tag = self.tags[h.shape as usize];
            return Some(SurfaceHit {
                t: h.t,
                point: ray.origin + h.t * ray.dir,
                normal: h.normal,
                class: tag.class,
                actor: tag.actor,
                shape: h.shape,
            });
        }
        ground_t.map(|t| {
            let mut point = ray.origin + t * ray.dir;
            point.z = 0.0;
            SurfaceHit {
                t,
                point,
                normal: Vec3::Z,
                class: self.ground.class_at(f64::from(point.x), f64::from(point.y)),
                actor: 0,
                shape: u32::MAX,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bob_follows_eq_10() {
        let bob = GaitBob {
            z0: 1.4,
            amplitude: [0.01, 0.04],
            frequency: [1.0, 2.0],
            speed: [0.5, 2.0],
            phase: 0.3,
        };
        assert_eq!(bob.amplitude_frequency(0.0), (0.0, 0.0));
        assert_eq!(bob.amplitude_frequency(0.2), (0.01, 1.0));
        let (a, f) = bob.amplitude_frequency(1.25);
        assert!((a - 0.025).abs() < 1e-12 && (f - 1.5).abs() < 1e-12);
        let t = 0.77;
        let want = 1.4 + a * (core::f64::consts::TAU * f * t + 0.3).sin();
        assert!((bob.height(t, 1.25) - want).abs() < 1e-12);
    }

    /// The quota draw as it was before [`LookChoices`] (looks of `oneocc sim --seed 7
    /// --frames 1`, sequences 0, 1, 2, 18, 27 for H3O and 0, 3 for QuadOcc): the default
    /// choices must keep every existing seed's look, bit for bit.
    #[test]
    fn the_default_look_draw_is_unchanged() {
        use crate::sequence::sequence_seed;
        use TimeOfDay::{Day, Dusk, Night};
        use Weather::{Clear, Fog, Rain};
        let h3o = [
            (0, Dusk, Rain, 0.0, 0.6067262454719955),
            (1, Day, Clear, 0.0, 0.0),
            (2, Day, Rain, 0.0, 0.5423813873405406),
            (18, Day, Fog, 0.02994851263388253, 0.0),
            (27, Night, Fog, 0.024200251480308722, 0.0),
        ];
        let quadocc = [(0, Day, Clear, 0.0, 0.0), (3, Dusk, Clear, 0.0, 0.0)];
        for (preset, table) in [(Preset::H3o, &h3o[..]), (Preset::QuadOcc, &quadocc[..])] {
            let cfg = SceneConfig::new(preset, 0.1);
            for &(k, time, weather, fog_density, rain_intensity) in table {
                let look = World::generate(sequence_seed(7, k), &cfg).look;
                let want = Look {
                    time,
                    weather,
                    fog_density,
                    rain_intensity,
                };
                assert_eq!(look, want, "{} sequence {k}", preset.name());
            }
        }
    }

    #[test]
    fn look_choices_restrict_the_draw() {
        assert_eq!(LookChoices::new(&[], &Weather::ALL), None);
        assert_eq!(LookChoices::new(&TimeOfDay::ALL, &[]), None);
        assert_eq!(
            LookChoices::new(&TimeOfDay::ALL, &Weather::ALL),
            Some(LookChoices::ALL)
        );
        let mut cfg = SceneConfig::new(Preset::H3o, 0.1);
        cfg.look_choices = LookChoices::new(&[TimeOfDay::Night], &[Weather::Fog]).unwrap();
        for seed in 0..20 {
            let look = World::generate(seed, &cfg).look;
            assert_eq!((look.time, look.weather), (TimeOfDay::Night, Weather::Fog));
            assert!((0.02..0.06).contains(&look.fog_density) && look.rain_intensity == 0.0);
        }
        // Two of three: both appear, the excluded one never; deterministic from the seed.
        cfg.look_choices = LookChoices::new(
            &[TimeOfDay::Day, TimeOfDay::Dusk],
            &[Weather::Clear, Weather::Rain],
        )
        .unwrap();
        let looks: Vec<Look> = (0..60).map(|s| World::generate(s, &cfg).look).collect();
        for t in TimeOfDay::ALL {
            let n = looks.iter().filter(|l| l.time == t).count();
            assert_eq!(n > 0, t != TimeOfDay::Night, "{} x{n}", t.name());
        }
        for w in Weather::ALL {
            let n = looks.iter().filter(|l| l.weather == w).count();
            assert_eq!(n > 0, w != Weather::Fog, "{} x{n}", w.name());
        }
        assert_eq!(World::generate(5, &cfg).look, looks[5]);
        // QuadOcc has no fog or rain quota: asked for alone, they are drawn evenly.
        let mut cfg = SceneConfig::new(Preset::QuadOcc, 0.1);
        cfg.look_choices =
            LookChoices::new(&TimeOfDay::ALL, &[Weather::Fog, Weather::Rain]).unwrap();
        let weathers: Vec<Weather> = (0..40)
            .map(|s| World::generate(s, &cfg).look.weather)
            .collect();
        assert!(weathers.contains(&Weather::Fog) && weathers.contains(&Weather::Rain));
        cfg.look_choices =
            LookChoices::new(&TimeOfDay::ALL, &[Weather::Clear, Weather::Fog]).unwrap();
        assert!((0..20).all(|s| World::generate(s, &cfg).look.weather == Weather::Clear));
    }

    #[test]
    fn worlds_are_deterministic_and_keep_the_ego_clear() {
        let cfg = SceneConfig::new(Preset::H3o, 10.0);
        let a = World::generate(42, &cfg);
        assert_eq!(a, World::generate(42, &cfg));
        assert_ne!(a, World::generate(43, &cfg));
        for k in 0..100 {
            let t = k as f64 * 0.1;
            let snap = a.snapshot(t);
            let cam = a.ego.state(t).0.position.as_vec3();
            assert!(
                snap.shapes.iter().all(|s| !s.contains(cam)),
                "camera inside a shape at t={t}"
            );
        }
    }
}
