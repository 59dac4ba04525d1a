//! The synthetic panoramic world (issue 4): a deterministic procedural street scene around a
//! walking robot, ray-cast rendering of ER panoramas (RGB, range, semantics), the raw PAL
//! annulus and a Livox-Mid-360-like LiDAR, the H3O and QuadOcc dataset formats, and the two
//! ground-truth pipelines of the OneOcc supplementary (Sec. 4.3-4.6 and 5.2-5.5).
//!
//! # Example
//!
//! ```
//! use sim::{Preset, SceneConfig, World};
//! // A seeded QuadOcc-like street scene of 4 s; the same seed gives the same world.
//! let config = SceneConfig::new(Preset::QuadOcc, 4.0);
//! let world = World::generate(7, &config);
//! assert_eq!(world.statics.len(), World::generate(7, &config).statics.len());
//! // The ego's body pose (the grid frame in the world) on its path, and an ER render there.
//! let (pose, _speed) = world.ego.state(1.0);
//! let snap = world.snapshot(1.0);
//! let cam = sim::ErCamera::new(ocam::Equirect::full_sphere(64, 32)?);
//! let frame = cam.render(&snap, &pose, &world.look, &world.lights, world.seed, 0);
//! assert_eq!(frame.rgb.len(), 64 * 32 * 3);
//! assert!(frame.depth.iter().any(|&d| d > 0.0)); // the ground is hit
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Frames
//! - **World**: right-handed, X east, Y north, Z up, ground at `z = 0`.
//! - **Body / grid frame** at the camera centre: X forward, Y left, Z up (the workspace's grid frame);
//!   a [`Pose`] places it in the world (`T_world<-body`).
//! - **H3O camera frame** (supplementary Eq. 11-12): X forward, Y right, Z up (left-handed),
//!   `T_world<-cam = T_world<-body F_y` with `F_y = diag(1, -1, 1)` ([`flip_y`]), so the grid
//!   frame of Eq. 13 at a reference frame is exactly the body frame there.
//! - **OCam camera frame** of the PAL: the toolbox's (x down the rows, y along the columns,
//!   front rays at negative z), turned into the body frame by `ocam::mount_up()`.
//!
//! # Classes
//! [`SimClass`] with the H3O and QuadOcc remaps documented in [`class`].

pub mod bvh;
pub mod class;
pub mod dataset;
pub mod geom;
pub mod gt_h3o;
pub mod gt_quadocc;
pub mod parallel;
pub mod pcd;
pub mod render;
pub mod rng;
pub mod sequence;
pub mod truth;
pub mod world;

pub use class::{SimClass, Taxonomy};
pub use render::{ErCamera, ErImage, LidarConfig, LidarPoint};
pub use world::{
    Look, LookChoices, Pose, Preset, SceneConfig, Snapshot, TimeOfDay, Weather, World, flip_y,
};
