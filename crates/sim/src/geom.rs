//! Primitive shapes of the world, their ray intersections (f32, metres) and surface samples.
//!
//! Shapes only turn about the vertical (yaw), which is all a street scene needs: boxes
//! (buildings, vehicle bodies), capped vertical cylinders (trunks, poles, people), ellipsoids
//! (crowns, heads, wheels seen from the side) and the ground plane `z = 0` (handled by the
//! scene, not here).

use glam::{Vec2, Vec3};

/// A ray `origin + t dir`, `dir` of unit length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Start point, world metres.
    pub origin: Vec3,
    /// Unit direction.
    pub dir: Vec3,
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: Vec3,
    /// Upper corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (union identity).
    pub const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };

    /// The smallest box holding both.
    pub fn union(self, o: Aabb) -> Aabb {
        Aabb {
            min: self.min.min(o.min),
            max: self.max.max(o.max),
        }
    }

    /// Centre point.
    pub fn centre(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    /// Slab test: the entry distance in `[t_min, t_max]`, if the ray meets the box there.
    /// `inv_dir` is `1 / ray.dir` per component.
    #[inline]
    pub fn hit(&self, origin: Vec3, inv_dir: Vec3, t_min: f32, t_max: f32) -> Option<f32> {
        let t0 = (self.min - origin) * inv_dir;
        let t1 = (self.max - origin) * inv_dir;
        let near = t0.min(t1).max_element().max(t_min);
        let far = t0.max(t1).min_element().min(t_max);
        (near <= far).then_some(near)
    }
}

/// A shape in world coordinates. `cos, sin` are of the yaw (rotation about +Z, counter-
/// clockwise seen from above) that takes the shape's local axes to the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A box of half extents `half` about `centre`, local X along the yaw heading.
    Box {
        /// Centre, world.
        centre: Vec3,
        /// `cos(yaw)`.
        cos: f32,
        /// `sin(yaw)`.
        sin: f32,
        /// Half extents along the local axes.
        half: Vec3,
    },
    /// A vertical cylinder with flat caps.
    Cylinder {
        /// Axis position (x, y), world.
        axis: Vec2,
        /// Bottom height.
        z0: f32,
        /// Top height.
        z1: f32,
        /// Radius.
        radius: f32,
    },
    /// An ellipsoid of semi-axes `radii` along the local axes.
    Ellipsoid {
        /// Centre, world.
        centre: Vec3,
        /// `cos(yaw)`.
        cos: f32,
        /// `sin(yaw)`.
        sin: f32,
        /// Semi-axes.
        radii: Vec3,
    },
}

/// Rotates `v` by the yaw `(cos, sin)` about +Z.
#[inline]
pub fn rotate(v: Vec3, cos: f32, sin: f32) -> Vec3 {
    Vec3::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y, v.z)
}

/// Rotates `v` by minus the yaw `(cos, sin)` about +Z.
#[inline]
pub fn unrotate(v: Vec3, cos: f32, sin: f32) -> Vec3 {
    Vec3::new(cos * v.x + sin * v.y, -sin * v.x + cos * v.y, v.z)
}

/// Smallest ray parameter accepted as a hit (self-intersection guard), metres.
pub const T_EPS: f32 = 1e-4;

impl Shape {
    /// The world bounding box.
    pub fn aabb(&self) -> Aabb {
        match *self {
            Shape::Box {
                centre,
                cos,
                sin,
                half,
            } => {
                let ext = Vec3::new(
                    cos.abs() * half.x + sin.abs() * half.y,
                    sin.abs() * half.x + cos.abs() * half.y,
                    half.z,
                );
                Aabb {
                    min: centre - ext,
                    max: centre + ext,
                }
            }
            Shape::Cylinder {
                axis,
                z0,
                z1,
                radius,
            } => Aabb {
                min: Vec3::new(axis.x - radius, axis.y - radius, z0),
                max: Vec3::new(axis.x + radius, axis.y + radius, z1),
            },
            Shape::Ellipsoid {
                centre,
                cos,
                sin,
                radii,
            } => {
                let ext = Vec3::new(
                    (cos * radii.x).hypot(sin * radii.y),
                    (sin * radii.x).hypot(cos * radii.y),
                    radii.z,
                );
                Aabb {
                    min: centre - ext,
                    max: centre + ext,
                }
            }
        }
    }

    /// Nearest entry of the ray into the shape with `T_EPS < t < t_max`: distance and unit
    /// outward normal. A ray starting inside sees nothing (shapes are closed solids).
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<(f32, Vec3)> {
        match *self {
            Shape::Box {
                centre,
                cos,
                sin,
                half,
            } => {
                let o = unrotate(ray.origin - centre, cos, sin);
                let d = unrotate(ray.dir, cos, sin);
                let inv = d.recip();
                let t0 = (-half - o) * inv;
                let t1 = (half - o) * inv;
                let lo = t0.min(t1);
                let hi = t0.max(t1);
                let near = lo.max_element();
                let far = hi.min_element();
                if near > far || near <= T_EPS || near >= t_max {
                    return None;
                }
                let n = if near == lo.x {
                    Vec3::new(-d.x.signum(), 0.0, 0.0)
                } else if near == lo.y {
                    Vec3::new(0.0, -d.y.signum(), 0.0)
                } else {
                    Vec3::new(0.0, 0.0, -d.z.signum())
                };
                Some((near, rotate(n, cos, sin)))
            }
            Shape::Cylinder {
                axis,
                z0,
                z1,
                radius,
            } => {
                let (o, d) = (ray.origin, ray.dir);
                let mut best: Option<(f32, Vec3)> = None;
                let (px, py) = (o.x - axis.x, o.y - axis.y);
                let a = d.x * d.x + d.y * d.y;
                if a > 1e-12 {
                    let b = px * d.x + py * d.y;
                    let c = px * px + py * py - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 && c > 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        let z = o.z + t * d.z;
                        if t > T_EPS && t < t_max && z >= z0 && z <= z1 {
                            let n = Vec3::new(px + t * d.x, py + t * d.y, 0.0) / radius;
                            best = Some((t, n));
                        }
                    }
                }
                if d.z.abs() > 1e-12 {
                    for (zc, nz) in [(z1, 1.0f32), (z0, -1.0)] {
                        // Only the cap facing the ray origin can be an entry.
                        if (o.z - zc) * nz <= 0.0 {
                            continue;
                        }
                        let t = (zc - o.z) / d.z;
                        if t > T_EPS && t < best.map_or(t_max, |b| b.0) {
                            let (x, y) = (px + t * d.x, py + t * d.y);
                            if x * x + y * y <= radius * radius {
                                best = Some((t, Vec3::new(0.0, 0.0, nz)));
                            }
                        }
                    }
                }
                best
            }
            Shape::Ellipsoid {
                centre,
                cos,
                sin,
                radii,
            } => {
                let o = unrotate(ray.origin - centre, cos, sin) / radii;
                let d = unrotate(ray.dir, cos, sin) / radii;
                let a = d.length_squared();
                let b = o.dot(d);
                let c = o.length_squared() - 1.0;
                let disc = b * b - a * c;
                if disc < 0.0 || c <= 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                if t <= T_EPS || t >= t_max {
                    return None;
                }
                let local = (o + t * d) / radii;
                Some((t, rotate(local, cos, sin).normalize_or_zero()))
            }
        }
    }

    /// Whether world point `p` lies inside the solid (boundary included).
    pub fn contains(&self, p: Vec3) -> bool {
        match *self {
            Shape::Box {
                centre,
                cos,
                sin,
                half,
            } => unrotate(p - centre, cos, sin)
                .abs()
                .cmple(half * 1.000_01)
                .all(),
            Shape::Cylinder {
                axis,
                z0,
                z1,
                radius,
            } => (p.x - axis.x).hypot(p.y - axis.y) <= radius * 1.000_01 && p.z >= z0 && p.z <= z1,
            Shape::Ellipsoid {
                centre,
                cos,
                sin,
                radii,
            } => (unrotate(p - centre, cos, sin) / radii).length_squared() <= 1.000_02,
        }
    }

    /// Points on the surface about `spacing` metres apart, each with the area it stands for
    /// (m^2): a regular grid on box faces and cylinder sides, rings on caps, a Fibonacci
    /// lattice on ellipsoids.
    pub fn surface_samples(&self, spacing: f32, out: &mut Vec<(Vec3, f32)>) {
        let steps = |len: f32| ((len / spacing).ceil() as usize).max(1);
        match *self {
            Shape::Box {
                centre,
                cos,
                sin,
                half,
            } => {
                for axis in 0..3 {
                    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                    let (nu, nv) = (steps(2.0 * half[u]), steps(2.0 * half[v]));
                    let area = 4.0 * half[u] * half[v] / (nu * nv) as f32;
                    for side in [-1.0f32, 1.0] {
                        for a in 0..nu {
                            for b in 0..nv {
                                let mut local = Vec3::ZERO;
                                local[axis] = side * half[axis];
                                local[u] = half[u] * (2.0 * (a as f32 + 0.5) / nu as f32 - 1.0);
                                local[v] = half[v] * (2.0 * (b as f32 + 0.5) / nv as f32 - 1.0);
                                out.push((centre + rotate(local, cos, sin), area));
                            }
                        }
                    }
                }
            }
            Shape::Cylinder {
                axis,
                z0,
                z1,
                radius,
            } => {
                let (na, nz) = (steps(core::f32::consts::TAU * radius), steps(z1 - z0));
                let area = core::f32::consts::TAU * radius * (z1 - z0) / (na * nz) as f32;
                for a in 0..na {
                    let phi = core::f32::consts::TAU * (a as f32 + 0.5) / na as f32;
                    for b in 0..nz {
                        let z = z0 + (z1 - z0) * (b as f32 + 0.5) / nz as f32;
                        out.push((
                            Vec3::new(axis.x + radius * phi.cos(), axis.y + radius * phi.sin(), z),
                            area,
                        ));
                    }
                }
                let rings = steps(radius);
                for z in [z0, z1] {
                    for r in 0..rings {
                        let rho = radius * (r as f32 + 0.5) / rings as f32;
                        let width = radius / rings as f32;
                        let n = steps(core::f32::consts::TAU * rho);
                        let area = core::f32::consts::TAU * rho * width / n as f32;
                        for a in 0..n {
                            let phi = core::f32::consts::TAU * (a as f32 + 0.5) / n as f32;
                            out.push((
                                Vec3::new(axis.x + rho * phi.cos(), axis.y + rho * phi.sin(), z),
                                area,
                            ));
                        }
                    }
                }
            }
            Shape::Ellipsoid {
                centre,
                cos,
                sin,
                radii,
            } => {
                // Knud Thomsen's approximation of the ellipsoid area (error < 1.1%).
                let p = 1.6075f32;
                let (a, b, c) = (radii.x.powf(p), radii.y.powf(p), radii.z.powf(p));
                let total =
                    4.0 * core::f32::consts::PI * ((a * b + a * c + b * c) / 3.0).powf(1.0 / p);
                let n = ((total / (spacing * spacing)).ceil() as usize).max(8);
                let area = total / n as f32;
                let golden = core::f32::consts::PI * (3.0 - 5f32.sqrt());
                for i in 0..n {
                    let z = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                    let r = (1.0 - z * z).max(0.0).sqrt();
                    let phi = golden * i as f32;
                    let unit = Vec3::new(r * phi.cos(), r * phi.sin(), z);
                    out.push((centre + rotate(unit * radii, cos, sin), area));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f32; 3], d: [f32; 3]) -> Ray {
        Ray {
            origin: Vec3::from(o),
            dir: Vec3::from(d).normalize(),
        }
    }

    #[test]
    fn box_cylinder_ellipsoid_hits() {
        let b = Shape::Box {
            centre: Vec3::new(5.0, 0.0, 1.0),
            cos: 1.0,
            sin: 0.0,
            half: Vec3::new(1.0, 2.0, 1.0),
        };
        let (t, n) = b
            .intersect(&ray([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]), 100.0)
            .unwrap();
        assert!((t - 4.0).abs() < 1e-5 && n == Vec3::NEG_X);
        // Turned by 90 deg the box's local X points along world Y.
        let (c, s) = (0.0f32, 1.0f32);
        let b = Shape::Box {
            centre: Vec3::new(5.0, 0.0, 1.0),
            cos: c,
            sin: s,
            half: Vec3::new(1.0, 2.0, 1.0),
        };
        let (t, _) = b
            .intersect(&ray([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]), 100.0)
            .unwrap();
        assert!((t - 3.0).abs() < 1e-5);
        let cyl = Shape::Cylinder {
            axis: Vec2::new(3.0, 0.0),
            z0: 0.0,
            z1: 2.0,
            radius: 0.5,
        };
        let (t, n) = cyl
            .intersect(&ray([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]), 100.0)
            .unwrap();
        assert!((t - 2.5).abs() < 1e-5 && (n - Vec3::NEG_X).length() < 1e-5);
        let (t, n) = cyl
            .intersect(&ray([3.0, 0.0, 5.0], [0.0, 0.0, -1.0]), 100.0)
            .unwrap();
        assert!((t - 3.0).abs() < 1e-5 && n == Vec3::Z);
        assert!(
            cyl.intersect(&ray([0.0, 0.0, 3.0], [1.0, 0.0, 0.0]), 100.0)
                .is_none()
        );
        let e = Shape::Ellipsoid {
            centre: Vec3::new(0.0, 4.0, 0.0),
            cos: 1.0,
            sin: 0.0,
            radii: Vec3::new(1.0, 2.0, 1.0),
        };
        let (t, n) = e
            .intersect(&ray([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]), 100.0)
            .unwrap();
        assert!((t - 2.0).abs() < 1e-5 && (n - Vec3::NEG_Y).length() < 1e-5);
        assert!(
            e.intersect(&ray([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]), 1.5)
                .is_none()
        );
    }

    #[test]
    fn samples_lie_on_the_surface_and_sum_to_the_area() {
        let shapes = [
            Shape::Box {
                centre: Vec3::new(1.0, 2.0, 3.0),
                cos: 0.6,
                sin: 0.8,
                half: Vec3::new(1.0, 0.5, 2.0),
            },
            Shape::Cylinder {
                axis: Vec2::new(1.0, 1.0),
                z0: 0.0,
                z1: 3.0,
                radius: 0.4,
            },
            Shape::Ellipsoid {
                centre: Vec3::ZERO,
                cos: 1.0,
                sin: 0.0,
                radii: Vec3::splat(2.0),
            },
        ];
        let areas = [
            2.0 * (2.0 * 1.0 + 2.0 * 4.0 + 1.0 * 4.0),
            0.0,
            16.0 * core::f32::consts::PI,
        ];
        for (shape, want) in shapes.iter().zip(areas) {
            let mut s = Vec::new();
            shape.surface_samples(0.05, &mut s);
            let aabb = shape.aabb();
            for &(p, _) in &s {
                assert!(shape.contains(p));
                assert!(p.cmpge(aabb.min - 1e-4).all() && p.cmple(aabb.max + 1e-4).all());
            }
            let total: f32 = s.iter().map(|x| x.1).sum();
            if want > 0.0 {
                assert!((total - want).abs() / want < 0.02, "{total} vs {want}");
            }
        }
    }
}
