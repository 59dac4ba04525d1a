//! A bounding-volume hierarchy over shapes: median split on the longest centroid axis,
//! flattened into an array, traversed with a fixed stack, nearest child first.

use glam::Vec3;

use crate::geom::{Aabb, Ray, Shape};

/// Largest primitive count in a leaf.
const LEAF: usize = 2;

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: first primitive; inner: index of the right child (the left one follows).
    first: u32,
    /// Primitives in a leaf, 0 for an inner node.
    count: u32,
}

/// A BVH over a list of shapes (the caller keeps per-shape attributes by index).
#[derive(Clone, Debug, Default)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Shape indices in leaf order.
    order: Vec<u32>,
}

/// A ray's nearest hit: distance, unit normal, shape index.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the ray, metres.
    pub t: f32,
    /// Outward unit normal at the hit.
    pub normal: Vec3,
    /// Index of the shape hit.
    pub shape: u32,
}

impl Bvh {
    /// Builds the hierarchy over `shapes`.
    pub fn build(shapes: &[Shape]) -> Self {
        let boxes: Vec<Aabb> = shapes.iter().map(Shape::aabb).collect();
        let mut order: Vec<u32> = (0..shapes.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * shapes.len().max(1));
        if !shapes.is_empty() {
            build_node(&boxes, &mut order, 0, shapes.len(), &mut nodes);
        }
        Self { nodes, order }
    }

    /// The nearest hit with `t < t_max` among `shapes` (the slice the BVH was built on).
    pub fn nearest(&self, shapes: &[Shape], ray: &Ray, t_max: f32) -> Option<Hit> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv = ray.dir.recip();
        let mut best: Option<Hit> = None;
        let mut limit = t_max;
        let mut stack = [0u32; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if node.bounds.hit(ray.origin, inv, 0.0, limit).is_none() {
                continue;
            }
            if node.count > 0 {
                let start = node.first as usize;
                for &s in &self.order[start..start + node.count as usize] {
                    if let Some((t, normal)) = shapes[s as usize].intersect(ray, limit) {
                        limit = t;
                        best = Some(Hit {
                            t,
                            normal,
                            shape: s,
                        });
                    }
                }
                continue;
            }
            let (left, right) = (stack[top] + 1, node.first);
            let tl = self.nodes[left as usize]
                .bounds
                .hit(ray.origin, inv, 0.0, limit);
            let tr = self.nodes[right as usize]
                .bounds
                .hit(ray.origin, inv, 0.0, limit);
            // Push the farther child first so the nearer one is visited next.
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    let (near, far) = if a <= b { (left, right) } else { (right, left) };
                    if top + 2 <= stack.len() {
                        stack[top] = far;
                        stack[top + 1] = near;
                        top += 2;
                    }
                }
                (Some(_), None) => {
                    stack[top] = left;
                    top += 1;
                }
                (None, Some(_)) => {
                    stack[top] = right;
                    top += 1;
                }
                (None, None) => {}
            }
        }
        best
    }
}

fn build_node(boxes: &[Aabb], order: &mut [u32], start: usize, end: usize, nodes: &mut Vec<Node>) {
    let bounds = order[start..end]
        .iter()
        .fold(Aabb::EMPTY, |b, &i| b.union(boxes[i as usize]));
    let me = nodes.len();
    nodes.push(Node {
        bounds,
        first: start as u32,
        count: (end - start) as u32,
    });
    if end - start <= LEAF {
        return;
    }
    let centres = order[start..end].iter().fold(Aabb::EMPTY, |b, &i| {
        let c = boxes[i as usize].centre();
        b.union(Aabb { min: c, max: c })
    });
    let extent = centres.max - centres.min;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let mid = (start + end) / 2;
    order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
        boxes[a as usize].centre()[axis].total_cmp(&boxes[b as usize].centre()[axis])
    });
    build_node(boxes, order, start, mid, nodes);
    let right = nodes.len() as u32;
    build_node(boxes, order, mid, end, nodes);
    nodes[me].first = right;
    nodes[me].count = 0;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn matches_brute_force() {
        let mut rng = Rng::new(3);
        let shapes: Vec<Shape> = (0..200)
            .map(|i| {
                let c = Vec3::new(
                    rng.range(-30.0, 30.0) as f32,
                    rng.range(-30.0, 30.0) as f32,
                    rng.range(0.0, 5.0) as f32,
                );
                let yaw = rng.range(0.0, core::f64::consts::TAU) as f32;
                match i % 3 {
                    0 => Shape::Box {
                        centre: c,
                        cos: yaw.cos(),
                        sin: yaw.sin(),
                        half: Vec3::new(1.0, 0.5, 0.8),
                    },
                    1 => Shape::Cylinder {
                        axis: c.truncate(),
                        z0: 0.0,
                        z1: c.z + 1.0,
                        radius: 0.3,
                    },
                    _ => Shape::Ellipsoid {
                        centre: c,
                        cos: yaw.cos(),
                        sin: yaw.sin(),
                        radii: Vec3::new(1.5, 0.7, 1.0),
                    },
                }
            })
            .collect();
        let bvh = Bvh::build(&shapes);
        for k in 0..2000 {
            let a = k as f32 * 0.0137;
            let ray = Ray {
                origin: Vec3::new(0.0, 0.0, 1.5),
                dir: Vec3::new(a.cos(), a.sin(), 0.2 * (a * 3.1).sin()).normalize(),
            };
            let brute = shapes
                .iter()
                .enumerate()
                .filter_map(|(i, s)| s.intersect(&ray, 100.0).map(|h| (h.0, i as u32)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let fast = bvh.nearest(&shapes, &ray, 100.0).map(|h| (h.t, h.shape));
            assert_eq!(brute.map(|b| b.1), fast.map(|f| f.1), "ray {k}");
        }
    }
}
