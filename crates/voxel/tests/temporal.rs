//! Temporal aggregation by pose: hand-computed shifts, invariants, bad lengths.

use glam::{DAffine3, DVec3};
use proptest::prelude::*;
use voxel::CartesianGrid;
use voxel::temporal::{LengthMismatch, PosedProbabilities, average_by_pose, softmax_in_place};

fn grid() -> CartesianGrid {
    // 8 x 6 x 4 voxels of 0.5 m, centred on the camera in x and y.
    CartesianGrid::new(DVec3::new(-2.0, -1.5, -1.0), DVec3::new(2.0, 1.5, 1.0), 0.5).unwrap()
}

/// Probabilities whose voxel `n` puts `0.5 + 0.5 * (n % 7) / 7` on class `n % classes` and
/// the rest evenly on the others (each voxel sums to 1).
fn probs(g: &CartesianGrid, classes: usize, salt: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(g.len() * classes);
    for n in 0..g.len() {
        let hot = (n + salt) % classes;
        let p = 0.5 + 0.5 * ((n + salt) % 7) as f32 / 7.0;
        for c in 0..classes {
            v.push(if c == hot {
                p
            } else {
                (1.0 - p) / (classes - 1) as f32
            });
        }
    }
    v
}

#[test]
fn a_forward_step_of_one_voxel_averages_with_the_next_voxel_of_the_past_frame() {
    // The robot moved 0.5 m forward (+X) since the past frame: the current voxel (i, j, k) is
    // the past frame's voxel (i + 1, j, k); the last row in X was not in the past grid.
    let g = grid();
    let c = 3;
    let (cur, past) = (probs(&g, c, 0), probs(&g, c, 5));
    let mut out = vec![0.0; cur.len()];
    let count = average_by_pose(
        &g,
        c,
        PosedProbabilities {
            probs: &cur,
            t_world_grid: DAffine3::from_translation(DVec3::new(10.5, 3.0, 0.0)),
        },
        &[PosedProbabilities {
            probs: &past,
            t_world_grid: DAffine3::from_translation(DVec3::new(10.0, 3.0, 0.0)),
        }],
        &mut out,
    )
    .unwrap();
    let [nx, ny, nz] = g.dims();
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                let n = g.linear([i, j, k]);
                for ch in 0..c {
                    let want = if i + 1 < nx {
                        0.5 * (cur[n * c + ch] + past[g.linear([i + 1, j, k]) * c + ch])
                    } else {
                        cur[n * c + ch]
                    };
                    assert!((out[n * c + ch] - want).abs() < 1e-6, "{i} {j} {k} {ch}");
                }
                assert_eq!(count[n], if i + 1 < nx { 2 } else { 1 });
            }
        }
    }
}

#[test]
fn a_quarter_turn_maps_voxels_by_the_rotation() {
    // The past grid is the current one turned +90 deg about Z (same origin): the current
    // voxel centred at (x, y, z) is the past one centred at (y, -x, z); the square 8 x 8
    // footprint maps onto itself, so every voxel averages two frames.
    let g =
        CartesianGrid::new(DVec3::new(-2.0, -2.0, -1.0), DVec3::new(2.0, 2.0, 1.0), 0.5).unwrap();
    let c = 2;
    let (cur, past) = (probs(&g, c, 1), probs(&g, c, 4));
    let mut out = vec![0.0; cur.len()];
    let turn = DAffine3::from_rotation_z(std::f64::consts::FRAC_PI_2);
    average_by_pose(
        &g,
        c,
        PosedProbabilities {
            probs: &cur,
            t_world_grid: DAffine3::IDENTITY,
        },
        &[PosedProbabilities {
            probs: &past,
            t_world_grid: turn,
        }],
        &mut out,
    )
    .unwrap();
    for (n, p) in g.centroids().into_iter().enumerate() {
        let q = DVec3::new(p.y, -p.x, p.z);
        let m = g.linear(g.index(q).unwrap());
        for ch in 0..c {
            let want = 0.5 * (cur[n * c + ch] + past[m * c + ch]);
            assert!((out[n * c + ch] - want).abs() < 1e-6);
        }
    }
}

#[test]
fn wrong_lengths_are_named() {
    let g = grid();
    let ok = probs(&g, 3, 0);
    let short = &ok[..ok.len() - 1];
    let mut out = vec![0.0; ok.len()];
    fn at(p: &[f32]) -> PosedProbabilities<'_> {
        PosedProbabilities {
            probs: p,
            t_world_grid: DAffine3::IDENTITY,
        }
    }
    let e = average_by_pose(&g, 3, at(&ok), &[at(&ok), at(short)], &mut out).unwrap_err();
    assert_eq!(
        e,
        LengthMismatch {
            which: 2,
            found: ok.len() - 1,
            expected: ok.len()
        }
    );
    let mut small = vec![0.0; 3];
    assert_eq!(
        average_by_pose(&g, 3, at(&ok), &[], &mut small)
            .unwrap_err()
            .which,
        usize::MAX
    );
}

#[test]
fn softmax_by_hand() {
    let mut v = [0.0, 3f32.ln(), 5.0, 5.0];
    softmax_in_place(&mut v, 2);
    assert!((v[0] - 0.25).abs() < 1e-6 && (v[1] - 0.75).abs() < 1e-6);
    assert!((v[2] - 0.5).abs() < 1e-6 && (v[3] - 0.5).abs() < 1e-6);
    let mut big = [1000.0f32, 0.0];
    softmax_in_place(&mut big, 2);
    assert_eq!(big, [1.0, 0.0], "no overflow");
}

proptest! {
    #[test]
    fn integer_voxel_moves_shift_indices_and_keep_distributions(
        dx in -3i32..=3, dy in -3i32..=3, dz in -1i32..=1, k in 1usize..4,
        base in prop::array::uniform3(-50.0f64..50.0),
    ) {
        // Past frame f (f = 1..k) sits f voxel steps (dx, dy, dz) behind the current one: the
        // current voxel (i, j, l) is its voxel (i + f dx, j + f dy, l + f dz) where that exists.
        let g = grid();
        let c = 4;
        let d = g.voxel_size();
        let step = DVec3::new(f64::from(dx), f64::from(dy), f64::from(dz)) * d;
        let origin = DVec3::from_array(base);
        let cur = probs(&g, c, 0);
        let pasts: Vec<Vec<f32>> = (1..=k).map(|f| probs(&g, c, 3 * f)).collect();
        let posed: Vec<PosedProbabilities> = pasts.iter().enumerate().map(|(f, p)| PosedProbabilities {
            probs: p,
            t_world_grid: DAffine3::from_translation(origin - step * (f + 1) as f64),
        }).collect();
        let mut out = vec![0.0; cur.len()];
        let count = average_by_pose(&g, c,
            PosedProbabilities { probs: &cur, t_world_grid: DAffine3::from_translation(origin) },
            &posed, &mut out).unwrap();
        let dims = g.dims().map(|n| n as i32);
        for n in 0..g.len() {
            let [i, j, l] = g.unlinear(n).map(|v| v as i32);
            let mut want = cur[n * c..(n + 1) * c].to_vec();
            let mut m = 1;
            for (f, p) in pasts.iter().enumerate() {
                let s = (f + 1) as i32;
                let q = [i + s * dx, j + s * dy, l + s * dz];
                if q.iter().zip(dims).all(|(&a, b)| (0..b).contains(&a)) {
                    let o = g.linear(q.map(|v| v as usize)) * c;
                    want.iter_mut().zip(&p[o..o + c]).for_each(|(w, v)| *w += v);
                    m += 1;
                }
            }
            prop_assert_eq!(usize::from(count[n]), m);
            let got = &out[n * c..(n + 1) * c];
            for (g_, w) in got.iter().zip(&want) {
                prop_assert!((g_ - w / m as f32).abs() < 1e-5);
            }
            prop_assert!((got.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
}
