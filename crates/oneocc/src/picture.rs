//! Pictures of label volumes for people (`oneocc predict --png`, `oneocc demo`): a bird's-eye
//! class map, the occupied voxels projected onto the panorama (and, for a PAL, onto its raw
//! annulus), side by side under a title and over a class legend. Text is drawn with a built-in 5 x 7 bitmap font (digits, capitals,
//! `-`, `.`, space and a lower-case `m` for metres); no font files.
//!
//! Geometry: the grid frame is X forward, Y left, Z up with the camera
//! at its origin; ER column `u` grows with azimuth to the right of forward. The bird's-eye
//! view is a map seen from above with the robot facing up: X forward is drawn up, Y left is
//! drawn left.

use glam::{DMat3, DVec2, DVec3};
use image::imageops::{self, FilterType};
use image::{Rgb, RgbImage};
use ocam::{Equirect, OcamModel};
use voxel::{CartesianGrid, ClassSet, EMPTY, LabelVolume, UNKNOWN};

/// Bird's-eye colour of a column with no occupied voxel and at least one known-empty one.
pub const EMPTY_COLOUR: [u8; 3] = [24, 24, 28];
/// The two greys of the diagonal hatching of an all-unknown (255) column.
pub const UNKNOWN_HATCH: [[u8; 3]; 2] = [[92, 92, 100], [124, 124, 132]];
/// A label past the end of the palette.
const OUT_OF_PALETTE: [u8; 3] = [255, 0, 255];
/// Fill of the ego marker; its outline is black.
const EGO_FILL: [u8; 3] = [255, 255, 255];
/// Colour of text and of the scale bar.
const INK: [u8; 3] = [235, 235, 235];
/// Background of the footer, header and legend strips.
const STRIP: [u8; 3] = [10, 10, 10];
/// The separator between pictures side by side.
const SEPARATOR: [u8; 3] = [200, 200, 200];
/// Separator width, pixels.
const SEPARATOR_PX: u32 = 3;

/// The bird's-eye map is about this many pixels along its longer side.
const BEV_TARGET_PX: f64 = 512.0;
/// Height of the bird's-eye footer that holds the scale bar.
const FOOTER_PX: u32 = 30;
/// Left end of the scale bar, pixels.
const BAR_X0: u32 = 12;
/// Row of the scale bar's middle, counted from the top of the footer.
const BAR_ROW: u32 = 15;
/// Scale bar lengths tried, metres, longest first: the first that fits in a third of the map.
const BAR_METRES: [f64; 4] = [10.0, 5.0, 2.0, 1.0];

/// Panorama brightness under the projected voxels.
const PANO_DIM: f32 = 0.45;
/// Opacity of a projected voxel over the dimmed panorama.
const DOT_ALPHA: f32 = 0.6;
/// Projected dot radius as a fraction of the voxel's apparent half size (below 1 leaves gaps).
const DOT_FILL: f64 = 0.75;

/// Glyph cell of the bitmap font (5 x 7 plus one column of spacing), unscaled.
const GLYPH_W: u32 = 5;
const GLYPH_H: u32 = 7;
const GLYPH_ADVANCE: u32 = 6;

/// What a bird's-eye column shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Column {
    /// The label of its highest occupied voxel.
    Occupied(u8),
    /// No occupied voxel, at least one known empty.
    Empty,
    /// Every voxel unknown (255).
    Unknown,
}

/// The column `(i, j)` of `volume`, looked at from above.
fn column(volume: &LabelVolume, i: usize, j: usize) -> Column {
    let nz = volume.dims()[2];
    let start = volume.linear([i, j, 0]);
    let labels = &volume.as_slice()[start..start + nz];
    if let Some(&l) = labels.iter().rev().find(|&&l| l != EMPTY && l != UNKNOWN) {
        Column::Occupied(l)
    } else if labels.contains(&EMPTY) {
        Column::Empty
    } else {
        Column::Unknown
    }
}

/// Colour of `label` in `palette` (magenta past its end).
fn colour(palette: &[[u8; 3]], label: u8) -> [u8; 3] {
    palette
        .get(usize::from(label))
        .copied()
        .unwrap_or(OUT_OF_PALETTE)
}

/// Side `s` of the square pixel block of one voxel in the bird's-eye view: the map is about
/// 512 pixels along its longer side (8 for 64 x 64, 4 for 128 x 128), at least 1.
pub fn bev_block_size(grid: &CartesianGrid) -> u32 {
    let [nx, ny, _] = grid.dims();
    (BEV_TARGET_PX / nx.max(ny) as f64).round().max(1.0) as u32
}

/// Continuous bird's-eye pixel `(column, row)` of grid-frame point `(x, y)` for block size
/// `s`: X forward goes up, Y left goes left.
fn bev_pixel(grid: &CartesianGrid, s: u32, x: f64, y: f64) -> DVec2 {
    let [nx, ny, _] = grid.dims();
    let (min, d, s) = (grid.min(), grid.voxel_size(), f64::from(s));
    DVec2::new(
        (ny as f64 - (y - min.y) / d) * s,
        (nx as f64 - (x - min.x) / d) * s,
    )
}

/// The scale bar: its length in metres (10, 5, 2 or 1: the longest within a third of the
/// map's width) and in pixels, `metres / voxel * s`.
fn scale_bar(grid: &CartesianGrid, s: u32) -> (f64, u32) {
    let width_m = grid.dims()[1] as f64 * grid.voxel_size();
    let metres = BAR_METRES
        .into_iter()
        .find(|&m| m <= width_m / 3.0)
        .unwrap_or(BAR_METRES[BAR_METRES.len() - 1]);
    let px = (metres / grid.voxel_size() * f64::from(s)).round() as u32;
    (metres, px)
}

/// Bird's-eye class map of `volume` on `grid`: for each `(i, j)` column the palette colour of
/// its highest occupied voxel (label neither 0 nor 255) as an `s x s` block
/// ([`bev_block_size`]), [`EMPTY_COLOUR`] where nothing is occupied, [`UNKNOWN_HATCH`] stripes
/// where every voxel is unknown. X forward is up and Y left is left, so block `(i, j)` has its
/// top-left corner at pixel `((Ny - 1 - j) s, (Nx - 1 - i) s)`. The ego is a white triangle
/// with a black outline pointing forward, centred on the grid origin; a footer below the map
/// holds a metre scale bar with its label.
///
/// # Panics
/// If the volume's dims are not the grid's.
pub fn bev(volume: &LabelVolume, grid: &CartesianGrid, palette: &[[u8; 3]]) -> RgbImage {
    assert_eq!(volume.dims(), grid.dims(), "bev: volume and grid differ");
    let [nx, ny, _] = grid.dims();
    let s = bev_block_size(grid);
    let (w, map_h) = (ny as u32 * s, nx as u32 * s);
    let mut img = RgbImage::from_pixel(w, map_h + FOOTER_PX, Rgb(STRIP));
    for i in 0..nx {
        for j in 0..ny {
            let (x0, y0) = ((ny - 1 - j) as u32 * s, (nx - 1 - i) as u32 * s);
            let col = column(volume, i, j);
            for y in y0..y0 + s {
                for x in x0..x0 + s {
                    let c = match col {
                        Column::Occupied(l) => colour(palette, l),
                        Column::Empty => EMPTY_COLOUR,
                        Column::Unknown => UNKNOWN_HATCH[(((x + y) / 3) % 2) as usize],
                    };
                    img.put_pixel(x, y, Rgb(c));
                }
            }
        }
    }
    let origin = bev_pixel(grid, s, 0.0, 0.0);
    draw_ego(&mut img, origin, ego_size(s), map_h);
    let (metres, px) = scale_bar(grid, s);
    let bar = map_h + BAR_ROW;
    fill_rect(&mut img, BAR_X0 as i64, bar as i64 - 1, px, 3, INK);
    for x in [BAR_X0, BAR_X0 + px.max(2) - 2] {
        fill_rect(&mut img, x as i64, bar as i64 - 6, 2, 13, INK);
    }
    let label = format!("{metres} m");
    draw_text(&mut img, BAR_X0 + px + 8, bar - GLYPH_H, &label, 2, INK);
    img
}

/// Apex-to-centroid size of the ego marker for block size `s`, pixels.
fn ego_size(s: u32) -> f64 {
    (2.0 * f64::from(s)).max(8.0)
}

/// The ego marker: a triangle pointing up (forward) with its centroid at `centre`, apex
/// `size` above it, white inside a black outline, clipped to the map rows `0..map_h`.
fn draw_ego(img: &mut RgbImage, centre: DVec2, size: f64, map_h: u32) {
    let corners = [
        centre + DVec2::new(0.0, -size),
        centre + DVec2::new(0.8 * size, 0.5 * size),
        centre + DVec2::new(-0.8 * size, 0.5 * size),
    ];
    // Clockwise on screen (y down), so `(-d.y, d.x)` is each edge's inward unit normal and
    // `n . (p - a)` how far `p` is inside edge `a -> b`.
    let edges: Vec<(DVec2, DVec2)> = (0..3)
        .map(|e| {
            let (a, b) = (corners[e], corners[(e + 1) % 3]);
            let d = (b - a).normalize();
            (a, DVec2::new(-d.y, d.x))
        })
        .collect();
    let (lo, hi) = (centre - size - 1.0, centre + size + 1.0);
    for y in lo.y.floor().max(0.0) as u32..(hi.y.ceil().max(0.0) as u32).min(map_h) {
        for x in lo.x.floor().max(0.0) as u32..(hi.x.ceil().max(0.0) as u32).min(img.width()) {
            let p = DVec2::new(f64::from(x) + 0.5, f64::from(y) + 0.5);
            let inside = edges
                .iter()
                .map(|(a, n)| n.dot(p - *a))
                .fold(f64::INFINITY, f64::min);
            if inside >= 0.0 {
                let c = if inside < 1.6 { [0, 0, 0] } else { EGO_FILL };
                img.put_pixel(x, y, Rgb(c));
            }
        }
    }
}

/// One occupied voxel as seen in a panorama.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Dot {
    /// Continuous image position.
    at: DVec2,
    /// Radius, pixels.
    radius: f64,
    /// Its label.
    label: u8,
    /// Distance of its centroid from the camera, metres.
    distance: f64,
}

/// The occupied voxels of `volume` projected into an image of `size` pixels showing ER
/// geometry `er` (the ER formulas scaled by `size / (er.width, er.height)`), farthest first.
/// Voxels outside `er`'s band are left out. A dot's radius is [`DOT_FILL`] of the voxel's
/// apparent half size, at least 1 pixel and at most 0.7 % of the image width (or 2 pixels).
fn dots(volume: &LabelVolume, grid: &CartesianGrid, er: &Equirect, size: [u32; 2]) -> Vec<Dot> {
    let scale = DVec2::new(
        f64::from(size[0]) / f64::from(er.width()),
        f64::from(size[1]) / f64::from(er.height()),
    );
    let [az0, az1] = er.azimuth_range();
    let px_per_rad = f64::from(size[0]) / (az1 - az0);
    let max_radius = (0.007 * f64::from(size[0])).max(2.0);
    let half = 0.5 * grid.voxel_size();
    occupied_dots(volume, grid, |p| {
        let radius = (DOT_FILL * half / p.length() * px_per_rad).clamp(1.0, max_radius);
        Some((er.pixel(p)? * scale, radius))
    })
}

/// The occupied voxels of `volume` whose centroid `p` `place(p)` puts in the image (its
/// position and dot radius), farthest first.
fn occupied_dots(
    volume: &LabelVolume,
    grid: &CartesianGrid,
    place: impl Fn(DVec3) -> Option<(DVec2, f64)>,
) -> Vec<Dot> {
    let mut out: Vec<Dot> = volume
        .as_slice()
        .iter()
        .enumerate()
        .filter(|&(_, &l)| l != EMPTY && l != UNKNOWN)
        .filter_map(|(n, &label)| {
            let p: DVec3 = grid.centroid(grid.unlinear(n));
            let (at, radius) = place(p)?;
            Some(Dot {
                at,
                radius,
                label,
                distance: p.length(),
            })
        })
        .collect();
    out.sort_by(|a, b| b.distance.total_cmp(&a.distance));
    out
}

/// The occupied voxels of `volume` seen through a raw camera `model` posed by
/// `R_grid<-cam = rotation` (the camera at the grid origin), in its image: every centroid in
/// front of the lens (within the model's valid range) at `world2cam(R^T p)` whose sensor
/// radius lies in `annulus` (the lens's ring; voxels outside its band would land off it),
/// farthest first.
/// A dot's radius is [`DOT_FILL`] of the image distance between the centroid and a point half
/// a voxel beside it (perpendicular to the ray, horizontal), at least 1 pixel and at most
/// 0.7 % of the image width (or 2 pixels).
fn raw_dots(
    volume: &LabelVolume,
    grid: &CartesianGrid,
    model: &OcamModel,
    rotation: DMat3,
    annulus: [f64; 2],
) -> Vec<Dot> {
    let to_cam = rotation.transpose();
    let project = |p: DVec3| -> Option<DVec2> {
        let dir = to_cam * p;
        model.world2cam_exact(dir)?;
        let [row, col] = model.world2cam(dir);
        if !(annulus[0]..=annulus[1]).contains(&model.sensor_radius(row, col)) {
            return None;
        }
        // OCam (row, col) has integer pixel centres; continuous image coordinates are + 0.5.
        Some(DVec2::new(col + 0.5, row + 0.5))
    };
    let max_radius = (0.007 * f64::from(model.width())).max(2.0);
    let half = 0.5 * grid.voxel_size();
    occupied_dots(volume, grid, |p| {
        let at = project(p)?;
        let side = DVec3::Z.cross(p).try_normalize().unwrap_or(DVec3::Y);
        let beside = project(p + half * side).unwrap_or(at);
        Some((at, (DOT_FILL * at.distance(beside)).clamp(1.0, max_radius)))
    })
}

/// `dots` (farthest first) painted onto `pano`: each a filled disc in its class colour
/// blended at 60 % over the image dimmed to 45 %, wrapped across the left and right edges
/// when `wraps`.
fn paint(pano: &RgbImage, dots: &[Dot], wraps: bool, palette: &[[u8; 3]]) -> RgbImage {
    let (w, h) = pano.dimensions();
    let mut top: Vec<Option<[u8; 3]>> = vec![None; w as usize * h as usize];
    for dot in dots {
        let c = colour(palette, dot.label);
        let (r, r2) = (dot.radius, dot.radius * dot.radius);
        let ys = (dot.at.y - r).floor().max(0.0) as i64
            ..=(dot.at.y + r).ceil().min(f64::from(h) - 1.0) as i64;
        for y in ys {
            for x in (dot.at.x - r).floor() as i64..=(dot.at.x + r).ceil() as i64 {
                let d = DVec2::new(x as f64 + 0.5, y as f64 + 0.5) - dot.at;
                if d.length_squared() > r2 {
                    continue;
                }
                let x = if wraps { x.rem_euclid(i64::from(w)) } else { x };
                if (0..i64::from(w)).contains(&x) {
                    top[y as usize * w as usize + x as usize] = Some(c);
                }
            }
        }
    }
    let mut out = RgbImage::new(w, h);
    for (n, (dst, src)) in out.pixels_mut().zip(pano.pixels()).enumerate() {
        let dim = src.0.map(|v| (f32::from(v) * PANO_DIM).round() as u8);
        dst.0 = match top[n] {
            Some(c) => blend(c, dim, DOT_ALPHA),
            None => dim,
        };
    }
    out
}

/// The occupied voxels of `volume` on `grid` projected onto `pano`, an image of any size with
/// ER geometry `er` (its formulas scaled to the image size): every occupied centroid (grid
/// frame, camera at the origin) is a filled dot in its class colour, sized by its apparent
/// size, farthest first so that near voxels end on top, blended at 60 % over the panorama
/// dimmed to 45 %. A full turn wraps dots across the left and right edges.
///
/// # Panics
/// If the volume's dims are not the grid's.
pub fn projected(
    pano: &RgbImage,
    volume: &LabelVolume,
    grid: &CartesianGrid,
    er: &Equirect,
    palette: &[[u8; 3]],
) -> RgbImage {
    assert_eq!(
        volume.dims(),
        grid.dims(),
        "projected: volume and grid differ"
    );
    let (w, h) = pano.dimensions();
    let dots = dots(volume, grid, er, [w, h]);
    paint(pano, &dots, er.is_full_turn(), palette)
}

/// The occupied voxels of `volume` on `grid` projected onto `frame.raw`, an image of
/// `frame.model`'s size (inside `frame.annulus`), drawn as [`projected`] draws them.
///
/// # Panics
/// If the volume's dims are not the grid's.
pub fn projected_raw(
    frame: &PalFrame<'_>,
    volume: &LabelVolume,
    grid: &CartesianGrid,
    palette: &[[u8; 3]],
) -> RgbImage {
    assert_eq!(
        volume.dims(),
        grid.dims(),
        "projected_raw: volume and grid differ"
    );
    let dots = raw_dots(volume, grid, frame.model, frame.rotation, frame.annulus);
    paint(frame.raw, &dots, false, palette)
}

/// `alpha a + (1 - alpha) b`, rounded.
fn blend(a: [u8; 3], b: [u8; 3], alpha: f32) -> [u8; 3] {
    [0, 1, 2].map(|k| (alpha * f32::from(a[k]) + (1.0 - alpha) * f32::from(b[k])).round() as u8)
}

/// `images` in a row, each scaled (bilinear) to the height of the first with its aspect
/// kept, with a thin light separator between neighbours.
///
/// # Panics
/// If `images` is empty.
pub fn side_by_side(images: &[&RgbImage]) -> RgbImage {
    let h = images.first().expect("side_by_side: no images").height();
    let scaled: Vec<RgbImage> = images
        .iter()
        .map(|img| {
            if img.height() == h {
                (*img).clone()
            } else {
                let w = (f64::from(img.width()) * f64::from(h) / f64::from(img.height()))
                    .round()
                    .max(1.0) as u32;
                imageops::resize(*img, w, h, FilterType::Triangle)
            }
        })
        .collect();
    let w =
        scaled.iter().map(RgbImage::width).sum::<u32>() + SEPARATOR_PX * (scaled.len() as u32 - 1);
    let mut out = RgbImage::from_pixel(w, h, Rgb(SEPARATOR));
    let mut x = 0;
    for img in &scaled {
        imageops::replace(&mut out, img, i64::from(x), 0);
        x += img.width() + SEPARATOR_PX;
    }
    out
}

/// `images` one under the other, left-aligned on the strip colour (as wide as the widest).
fn stacked(images: &[&RgbImage]) -> RgbImage {
    let w = images.iter().map(|i| i.width()).max().unwrap_or(0);
    let h = images.iter().map(|i| i.height()).sum();
    let mut out = RgbImage::from_pixel(w, h, Rgb(STRIP));
    let mut y = 0;
    for img in images {
        imageops::replace(&mut out, *img, 0, i64::from(y));
        y += img.height();
    }
    out
}

/// Legend swatch side and the gaps of a legend entry, pixels.
const SWATCH_PX: u32 = 16;
const LEGEND_ROW_PX: u32 = 26;
const LEGEND_GAP_PX: u32 = 22;

/// A class legend strip `width` pixels wide: a colour swatch and the name of every class of
/// `class_set` (labels 1..C) in capitals, then `EMPTY` and `UNKNOWN` as the bird's-eye view
/// shows them, in rows that wrap at the width.
pub fn legend(class_set: &ClassSet, width: u32) -> RgbImage {
    let mut entries: Vec<(&str, Option<[u8; 3]>)> = class_set.names[1..]
        .iter()
        .zip(&class_set.palette[1..])
        .map(|(n, c)| (*n, Some(*c)))
        .collect();
    entries.push(("empty", Some(EMPTY_COLOUR)));
    entries.push(("unknown", None));
    // Lay out first to know the height.
    let entry_w = |name: &str| SWATCH_PX + 6 + text_width(name, 2);
    let mut places = Vec::with_capacity(entries.len());
    let (mut x, mut row) = (10, 0);
    for (name, _) in &entries {
        if x > 10 && x + entry_w(name) > width.saturating_sub(10) {
            (x, row) = (10, row + 1);
        }
        places.push((x, row));
        x += entry_w(name) + LEGEND_GAP_PX;
    }
    let rows = places.last().map_or(0, |p| p.1 + 1);
    let mut img = RgbImage::from_pixel(width, rows * LEGEND_ROW_PX + 8, Rgb(STRIP));
    for ((name, fill), (x, row)) in entries.iter().zip(places) {
        let y = 8 + row * LEGEND_ROW_PX;
        fill_rect(
            &mut img,
            x as i64 - 1,
            y as i64 - 1,
            SWATCH_PX + 2,
            SWATCH_PX + 2,
            INK,
        );
        for sy in y..y + SWATCH_PX {
            for sx in x..x + SWATCH_PX {
                let c = fill.unwrap_or(UNKNOWN_HATCH[(((sx + sy) / 3) % 2) as usize]);
                if sx < width && sy < img.height() {
                    img.put_pixel(sx, sy, Rgb(c));
                }
            }
        }
        draw_text(
            &mut img,
            x + SWATCH_PX + 6,
            y + 1,
            &name.to_ascii_uppercase(),
            2,
            INK,
        );
    }
    img
}

/// Header strip height, pixels.
const HEADER_PX: u32 = 36;

/// Full-turn panoramas wider than this (width / height) are shown front over back.
const SPLIT_ASPECT: f64 = 3.0;

/// The picture of one volume: a header with `title` in capitals (e.g. `prediction` or
/// `ground truth`), then [`bev`] and [`projected`] side by side, then the [`legend`] of
/// `class_set`. The panorama is scaled to the map's height before the voxels are drawn, so
/// the dots stay sharp; a full-turn panorama wider than 3:1 (the QuadOcc unwrap) is cut into
/// its front half (azimuth -90..90 deg, forward in the middle) over its back half, each half
/// the map's height, so the picture stays about as wide as it is tall. Used alike for
/// predicted and ground-truth volumes, so the two pictures of a frame can be compared.
///
/// # Panics
/// If the volume's dims are not the grid's.
pub fn prediction_picture(
    pano: &RgbImage,
    volume: &LabelVolume,
    grid: &CartesianGrid,
    er: &Equirect,
    class_set: &ClassSet,
    title: &str,
) -> RgbImage {
    let map = bev(volume, grid, class_set.palette);
    let view = er_view(pano, volume, grid, er, class_set.palette, map.height());
    titled(&side_by_side(&[&map, &view]), title, class_set)
}

/// One PAL frame as the pictures show it.
pub struct PalFrame<'a> {
    /// The raw annulus, an image of `model`'s size.
    pub raw: &'a RgbImage,
    /// The raw camera.
    pub model: &'a OcamModel,
    /// Its pose `R_grid<-cam`.
    pub rotation: DMat3,
    /// The lens's ring `[r_in, r_out]`, sensor radius in `model`'s pixels.
    pub annulus: [f64; 2],
    /// The unwarped strip.
    pub strip: &'a RgbImage,
    /// The strip's ER geometry.
    pub er: &'a Equirect,
}

/// A PAL frame's picture of one volume, as [`prediction_picture`] with three panels: the
/// [`bev`] map, the voxels projected onto the raw annulus (scaled to the map's height with
/// its calibration, [`OcamModel::resized`]; the ring's radii scale with the columns) and onto the unwarped strip (front half over back
/// half). Fails only if the calibration cannot be resized.
///
/// # Panics
/// If the volume's dims are not the grid's.
pub fn pal_picture(
    frame: &PalFrame<'_>,
    volume: &LabelVolume,
    grid: &CartesianGrid,
    class_set: &ClassSet,
    title: &str,
) -> Result<RgbImage, ocam::ModelError> {
    let map = bev(volume, grid, class_set.palette);
    let h = map.height();
    let (raw_w, raw_h) = frame.raw.dimensions();
    let w = (f64::from(raw_w) * f64::from(h) / f64::from(raw_h))
        .round()
        .max(1.0) as u32;
    let small = frame.model.resized(w, h)?;
    let img = imageops::resize(frame.raw, w, h, FilterType::Triangle);
    let scale = f64::from(w) / f64::from(frame.model.width());
    let small_frame = PalFrame {
        raw: &img,
        model: &small,
        annulus: frame.annulus.map(|r| r * scale),
        ..*frame
    };
    let palette = class_set.palette;
    let annulus = projected_raw(&small_frame, volume, grid, palette);
    let view = er_view(frame.strip, volume, grid, frame.er, palette, h);
    Ok(titled(
        &side_by_side(&[&map, &annulus, &view]),
        title,
        class_set,
    ))
}

/// The voxels projected onto `pano` (ER geometry `er`) at `height` pixels: the panorama
/// scaled to that height before the voxels are drawn, a full turn wider than 3:1 cut into its
/// front half over its back half (each half that height less the separator).
fn er_view(
    pano: &RgbImage,
    volume: &LabelVolume,
    grid: &CartesianGrid,
    er: &Equirect,
    palette: &[[u8; 3]],
    height: u32,
) -> RgbImage {
    let aspect = f64::from(pano.width()) / f64::from(pano.height());
    let split = er.is_full_turn() && aspect > SPLIT_ASPECT;
    let h = if split {
        (height - SEPARATOR_PX) / 2
    } else {
        height
    };
    let w = (aspect * f64::from(h)).round().max(1.0) as u32;
    let pano = imageops::resize(pano, w, h, FilterType::Triangle);
    let view = projected(&pano, volume, grid, er, palette);
    if split {
        front_over_back(&view, height)
    } else {
        view
    }
}

/// `body` under a header with `title` in capitals and over the [`legend`] of `class_set`.
fn titled(body: &RgbImage, title: &str, class_set: &ClassSet) -> RgbImage {
    let mut header = RgbImage::from_pixel(body.width(), HEADER_PX, Rgb(STRIP));
    let title = title.to_ascii_uppercase();
    draw_text(
        &mut header,
        12,
        (HEADER_PX - 3 * GLYPH_H) / 2,
        &title,
        3,
        INK,
    );
    let legend = legend(class_set, body.width());
    stacked(&[&header, body, &legend])
}

/// A full-turn panorama cut in two rows with a separator: the front half (columns
/// `W/4 .. W/4 + W/2`, forward in the middle) over the back half (the rest, wrapped, straight
/// behind in the middle), each labelled in its top-left corner, on a canvas `height` pixels
/// tall (at least twice the image's height plus the separator).
fn front_over_back(img: &RgbImage, height: u32) -> RgbImage {
    let (w, h) = img.dimensions();
    let (a, b) = (w / 4, w / 4 + w / 2);
    let mut out = RgbImage::from_pixel(w - w / 2, height, Rgb(SEPARATOR));
    let front = imageops::crop_imm(img, a, 0, b - a, h).to_image();
    let back_right = imageops::crop_imm(img, b, 0, w - b, h).to_image();
    let back_left = imageops::crop_imm(img, 0, 0, a, h).to_image();
    let y = i64::from(h + SEPARATOR_PX);
    imageops::replace(&mut out, &front, 0, 0);
    imageops::replace(&mut out, &back_right, 0, y);
    imageops::replace(&mut out, &back_left, i64::from(w - b), y);
    for (text, y) in [("FRONT", 0), ("BACK", h + SEPARATOR_PX)] {
        fill_rect(
            &mut out,
            0,
            i64::from(y),
            text_width(text, 2) + 8,
            20,
            STRIP,
        );
        draw_text(&mut out, 4, y + 3, text, 2, INK);
    }
    out
}

/// Fills the rectangle at `(x, y)` of `w x h` pixels, clipped to the image.
fn fill_rect(img: &mut RgbImage, x: i64, y: i64, w: u32, h: u32, c: [u8; 3]) {
    let (iw, ih) = (i64::from(img.width()), i64::from(img.height()));
    for py in y.max(0)..(y + i64::from(h)).min(ih) {
        for px in x.max(0)..(x + i64::from(w)).min(iw) {
            img.put_pixel(px as u32, py as u32, Rgb(c));
        }
    }
}

/// The 5 x 7 bitmap of `c` (rows top down, bit 4 = left column): digits, `A`-`Z`, a lower
/// case `m` (metres; other lower-case letters are drawn as capitals), `-`, `.` and space;
/// `None` for anything else.
fn glyph(c: char) -> Option<[u8; 7]> {
    let c = if c == 'm' { c } else { c.to_ascii_uppercase() };
    Some(match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        'm' => [0x00, 0x00, 0x1A, 0x15, 0x15, 0x15, 0x15],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ' ' => [0x00; 7],
        _ => return None,
    })
}

/// Width in pixels of `text` drawn at integer `scale` (no trailing spacing).
pub fn text_width(text: &str, scale: u32) -> u32 {
    let n = text.chars().count() as u32;
    (n * GLYPH_ADVANCE).saturating_sub(GLYPH_ADVANCE - GLYPH_W) * scale
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel a `scale x scale`
/// square, clipped to the image; a character without a glyph leaves a blank cell.
fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, c: [u8; 3]) {
    for (n, ch) in text.chars().enumerate() {
        let Some(rows) = glyph(ch) else { continue };
        let cx = x + n as u32 * GLYPH_ADVANCE * scale;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits & (0x10 >> col) != 0 {
                    let (px, py) = (cx + col * scale, y + r as u32 * scale);
                    fill_rect(img, i64::from(px), i64::from(py), scale, scale, c);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use voxel::{H3O, QUADOCC};

    fn px(img: &RgbImage, x: u32, y: u32) -> [u8; 3] {
        img.get_pixel(x, y).0
    }

    /// Every pixel of the `s x s` block of voxel column `(i, j)`.
    fn block(img: &RgbImage, grid: &CartesianGrid, i: usize, j: usize) -> Vec<[u8; 3]> {
        let [nx, ny, _] = grid.dims();
        let s = bev_block_size(grid);
        let (x0, y0) = ((ny - 1 - j) as u32 * s, (nx - 1 - i) as u32 * s);
        (y0..y0 + s)
            .flat_map(|y| (x0..x0 + s).map(move |x| (x, y)))
            .map(|(x, y)| px(img, x, y))
            .collect()
    }

    #[test]
    fn bev_shows_the_highest_occupied_voxel_forward_up_left_left() {
        let grid = CartesianGrid::paper(0.4).unwrap();
        assert_eq!(bev_block_size(&grid), 8);
        let mut vol = LabelVolume::filled(grid.dims(), 0);
        // A building pillar ahead-left, a person standing on a car's roof behind-right, a road
        // voxel under an unknown one, and an all-unknown column.
        for k in 0..5 {
            vol.set([40, 50, k], 3);
        }
        vol.set([10, 5, 1], 5);
        vol.set([10, 5, 6], 9);
        vol.set([20, 20, 0], 1);
        vol.set([20, 20, 7], 255);
        for k in 0..8 {
            vol.set([30, 10, k], 255);
        }
        let img = bev(&vol, &grid, H3O.palette);
        assert_eq!(img.dimensions(), (512, 512 + FOOTER_PX));
        let only = |b: Vec<[u8; 3]>, c: [u8; 3]| b.iter().all(|&p| p == c);
        assert!(only(block(&img, &grid, 40, 50), H3O.palette[3]));
        assert!(only(block(&img, &grid, 10, 5), H3O.palette[9]));
        assert!(only(block(&img, &grid, 20, 20), H3O.palette[1]));
        assert!(only(block(&img, &grid, 0, 0), EMPTY_COLOUR));
        let hatch = block(&img, &grid, 30, 10);
        assert!(hatch.iter().all(|p| UNKNOWN_HATCH.contains(p)));
        assert!(UNKNOWN_HATCH.iter().all(|c| hatch.contains(c)));
        // Forward (i = 40, x = 3.4 m) is in the upper half, left (j = 50, y = 7.4 m) in the
        // left half: the block's top-left corner is at (104, 184).
        assert_eq!(px(&img, 104, 184), H3O.palette[3]);
        assert_eq!(px(&img, 103, 184), EMPTY_COLOUR);
        assert_eq!(px(&img, 104, 183), EMPTY_COLOUR);
        assert_eq!(px(&img, 111, 191), H3O.palette[3]);
        assert_eq!(px(&img, 112, 191), EMPTY_COLOUR);
        // A label the palette lacks is not silently a class colour.
        vol.set([0, 0, 0], 42);
        let img = bev(&vol, &grid, QUADOCC.palette);
        assert!(only(block(&img, &grid, 0, 0), OUT_OF_PALETTE));
    }

    #[test]
    fn the_ego_marker_sits_on_the_grid_origin_and_points_forward() {
        // Asymmetric bounds: the origin is at i = 8 of 32 (x) and j = 12 of 16 (y).
        let grid = CartesianGrid::new(
            DVec3::new(-4.0, -6.0, -1.0),
            DVec3::new(12.0, 2.0, 1.0),
            0.5,
        )
        .unwrap();
        assert_eq!(grid.dims(), [32, 16, 4]);
        let s = bev_block_size(&grid);
        assert_eq!(s, 16);
        let img = bev(&LabelVolume::filled(grid.dims(), 0), &grid, H3O.palette);
        let (ox, oy) = ((16 - 12) * s, (32 - 8) * s);
        assert_eq!((ox, oy), (64, 384));
        let white = |x, y| px(&img, x, y) == EGO_FILL;
        assert!(white(ox, oy) && white(ox - 1, oy - 1) && white(ox, oy - 10));
        // Pointing up: it reaches `size` = 32 px ahead but only 16 px behind.
        let size = ego_size(s);
        let up = (0..oy)
            .rev()
            .take_while(|&y| px(&img, ox, y) != EMPTY_COLOUR)
            .count();
        let down = (oy..img.height())
            .take_while(|&y| px(&img, ox, y) != EMPTY_COLOUR)
            .count();
        assert!((up as f64 - size).abs() <= 1.0, "{up}");
        assert!((down as f64 - 0.5 * size).abs() <= 1.0, "{down}");
        // Black outline at the apex and the base, white inside, map outside.
        assert_eq!(px(&img, ox, oy - up as u32), [0, 0, 0]);
        assert_eq!(px(&img, ox, oy + down as u32 - 1), [0, 0, 0]);
        assert_eq!(px(&img, ox, oy - up as u32 - 1), EMPTY_COLOUR);
        let whites = img.pixels().filter(|p| p.0 == EGO_FILL).count();
        assert!(whites > 500 && whites < 1400, "{whites}");
    }

    /// Length of the run of scale-bar pixels on the bar's middle row.
    fn bar_run(img: &RgbImage) -> u32 {
        let y = img.height() - FOOTER_PX + BAR_ROW;
        (BAR_X0..img.width())
            .take_while(|&x| px(img, x, y) == INK)
            .count() as u32
    }

    #[test]
    fn the_scale_bar_is_metres_over_voxel_times_block() {
        for voxel in [0.4, 0.2] {
            let grid = CartesianGrid::paper(voxel).unwrap();
            let s = bev_block_size(&grid);
            let img = bev(&LabelVolume::filled(grid.dims(), 0), &grid, H3O.palette);
            assert_eq!(scale_bar(&grid, s), (5.0, 100));
            assert_eq!(bar_run(&img), (5.0 / voxel * f64::from(s)).round() as u32);
            assert_eq!(
                px(&img, BAR_X0 - 1, img.height() - FOOTER_PX + BAR_ROW),
                STRIP
            );
            // The ticks stand above the bar, and the label "5 m" follows it.
            let tick_top = img.height() - FOOTER_PX + BAR_ROW - 6;
            assert_eq!(px(&img, BAR_X0, tick_top), INK);
            assert_eq!(px(&img, BAR_X0 + 50, tick_top), STRIP);
            let label_x = BAR_X0 + 100 + 8;
            let inked = (label_x..label_x + text_width("5 m", 2))
                .flat_map(|x| (img.height() - FOOTER_PX..img.height()).map(move |y| (x, y)))
                .filter(|&(x, y)| px(&img, x, y) == INK)
                .count();
            assert!(inked > 40, "{inked}");
        }
        // An 8 m wide map gets a 2 m bar: 2 / 0.5 * 16 = 64 px.
        let grid = CartesianGrid::new(
            DVec3::new(-4.0, -6.0, -1.0),
            DVec3::new(12.0, 2.0, 1.0),
            0.5,
        )
        .unwrap();
        let img = bev(&LabelVolume::filled(grid.dims(), 0), &grid, H3O.palette);
        assert_eq!(bar_run(&img), 64);
    }

    /// Five voxels across (y in -1.25..1.25), ten deep (x in 0..5), one layer at z = 0.
    fn strip_grid() -> CartesianGrid {
        CartesianGrid::new(
            DVec3::new(0.0, -1.25, -0.25),
            DVec3::new(5.0, 1.25, 0.25),
            0.5,
        )
        .unwrap()
    }

    #[test]
    fn voxels_project_forward_to_the_centre_column_and_left_to_the_left() {
        let grid = strip_grid();
        let mut vol = LabelVolume::filled(grid.dims(), 0);
        vol.set([6, 2, 0], 3); // (3.25, 0, 0): straight ahead on the horizon
        vol.set([1, 4, 0], 9); // (0.75, 1.0, 0): ahead-left, near
        vol.set([9, 0, 0], 5); // (4.75, -1.0, 0): ahead-right, far
        vol.set([3, 3, 0], 255);
        let er = Equirect::full_sphere(1024, 512).unwrap();
        // The picture is a quarter of the geometry's size: the formulas scale.
        let d = dots(&vol, &grid, &er, [256, 128]);
        assert_eq!(d.len(), 3);
        assert!(
            d.windows(2).all(|w| w[0].distance >= w[1].distance),
            "far first"
        );
        let ahead = d.iter().find(|d| d.label == 3).unwrap();
        assert!(
            (ahead.at - DVec2::new(128.0, 64.0)).length() < 1e-9,
            "{:?}",
            ahead.at
        );
        let left = d.iter().find(|d| d.label == 9).unwrap();
        let az = -(1.0f64).atan2(0.75);
        let want = 128.0 + az / std::f64::consts::TAU * 256.0;
        assert!(
            left.at.x < 128.0 && (left.at.x - want).abs() < 1e-9,
            "{:?}",
            left.at
        );
        let right = d.iter().find(|d| d.label == 5).unwrap();
        assert!(right.at.x > 128.0);
        assert!(left.radius > right.radius, "nearer looks bigger");

        let pano = RgbImage::from_pixel(256, 128, Rgb([200, 100, 60]));
        let img = projected(&pano, &vol, &grid, &er, H3O.palette);
        assert_eq!(img.dimensions(), (256, 128));
        let dim = [90, 45, 27];
        assert_eq!(px(&img, 128, 64), blend(H3O.palette[3], dim, 0.6));
        let (lx, ly) = (left.at.x as u32, left.at.y as u32);
        assert_eq!(px(&img, lx, ly), blend(H3O.palette[9], dim, 0.6));
        // Nothing mirrored to the right, nothing above the horizon.
        assert_eq!(px(&img, 256 - lx, ly), dim);
        assert_eq!(px(&img, 128, 10), dim);
    }

    #[test]
    fn raw_dots_follow_the_up_mount_and_keep_to_the_annulus() {
        // The QuadOcc PAL (-50..+10 deg on radii 0.156 / 0.488 of 256 px), looking up with
        // the image top forward: forward is up the image, the robot's left (+Y) is right.
        let pal = sim::sequence::quadocc_pal(256).unwrap();
        let annulus = [pal.params.r_inner, pal.params.r_outer];
        let grid =
            CartesianGrid::new(DVec3::new(-4.0, -4.0, -2.0), DVec3::splat(4.0), 0.5).unwrap();
        let mut vol = LabelVolume::filled(grid.dims(), 0);
        vol.set([14, 8, 2], 3); // (3.25, 0.25, -0.75): ahead, 13 deg down
        vol.set([9, 12, 2], 5); // (0.75, 2.25, -0.75): left, nearer, 18 deg down
        vol.set([8, 8, 7], 4); // (0.25, 0.25, 1.75): 82 deg up, above the band
        vol.set([8, 8, 0], 6); // (0.25, 0.25, -1.75): 82 deg down, below it
        let d = raw_dots(&vol, &grid, &pal.model, ocam::mount_up(), annulus);
        assert_eq!(d.iter().map(|d| d.label).collect::<Vec<_>>(), [3, 5]);
        let centre = DVec2::splat(128.0);
        let (ahead, left) = (d[0].at - centre, d[1].at - centre);
        assert!(ahead.y < -annulus[0] && ahead.x > 0.0 && ahead.x < 0.1 * -ahead.y);
        assert!(
            left.x > annulus[0] && left.y.abs() < 0.5 * left.x,
            "{left:?}"
        );
        for dot in &d {
            let r = (dot.at - centre).length();
            assert!(r > annulus[0] && r < annulus[1], "{dot:?}");
        }
    }

    #[test]
    fn near_voxels_end_on_top_and_dots_wrap_at_the_seam() {
        // Two voxels on one ray (x = 1.25 and x = 3.75 at y = 0): the near one wins.
        let grid = strip_grid();
        let mut vol = LabelVolume::filled(grid.dims(), 0);
        vol.set([2, 2, 0], 1);
        vol.set([7, 2, 0], 4);
        let er = Equirect::full_sphere(360, 180).unwrap();
        let pano = RgbImage::new(360, 180);
        let img = projected(&pano, &vol, &grid, &er, H3O.palette);
        assert_eq!(px(&img, 180, 90), blend(H3O.palette[1], [0; 3], 0.6));
        // Straight behind (x < 0) lands on the seam and shows on both edges.
        let grid = CartesianGrid::new(
            DVec3::new(-1.0, -0.25, -0.25),
            DVec3::new(0.0, 0.25, 0.25),
            0.5,
        )
        .unwrap();
        let mut vol = LabelVolume::filled(grid.dims(), 0);
        vol.set([0, 0, 0], 10);
        let img = projected(&pano, &vol, &grid, &er, H3O.palette);
        let pole = blend(H3O.palette[10], [0; 3], 0.6);
        assert_eq!(px(&img, 0, 90), pole);
        assert_eq!(px(&img, 359, 90), pole);
    }

    #[test]
    fn side_by_side_matches_heights_with_a_separator() {
        let a = RgbImage::from_pixel(10, 20, Rgb([255, 0, 0]));
        let b = RgbImage::from_pixel(40, 10, Rgb([0, 0, 255]));
        let img = side_by_side(&[&a, &b]);
        assert_eq!(img.dimensions(), (10 + SEPARATOR_PX + 80, 20));
        assert_eq!(px(&img, 9, 19), [255, 0, 0]);
        assert_eq!(px(&img, 10, 5), SEPARATOR);
        assert_eq!(px(&img, 10 + SEPARATOR_PX, 0), [0, 0, 255]);
        assert_eq!(px(&img, 10 + SEPARATOR_PX + 79, 19), [0, 0, 255]);
    }

    #[test]
    fn the_font_covers_digits_capitals_and_the_metre() {
        let chars = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZm-.";
        let glyphs: Vec<[u8; 7]> = chars.chars().map(|c| glyph(c).unwrap()).collect();
        for (n, g) in glyphs.iter().enumerate() {
            assert!(g.iter().all(|&r| r < 0x20) && g.iter().any(|&r| r != 0));
            assert!(
                !glyphs[..n].contains(g),
                "{} repeats",
                chars.as_bytes()[n] as char
            );
        }
        assert_eq!(glyph('q'), glyph('Q'));
        assert_ne!(glyph('m'), glyph('M'));
        assert_eq!(glyph('#'), None);
        assert_eq!(text_width("5 m", 2), (3 * 6 - 1) * 2);
        let mut img = RgbImage::new(20, 10);
        draw_text(&mut img, 1, 1, "1", 1, INK);
        // '1': the stem in column 2, the foot across columns 1..=3 of the bottom row.
        assert_eq!(px(&img, 3, 1), INK);
        assert_eq!(px(&img, 1, 1), [0; 3]);
        assert!((2..=4).all(|x| px(&img, x, 7) == INK));
    }

    #[test]
    fn the_legend_has_every_class_swatch_and_the_picture_stacks_up() {
        let strip = legend(&QUADOCC, 600);
        for c in &QUADOCC.palette[1..] {
            assert!(strip.pixels().any(|p| p.0 == *c), "{c:?} missing");
        }
        assert!(strip.pixels().any(|p| p.0 == EMPTY_COLOUR));
        assert!(strip.pixels().any(|p| p.0 == UNKNOWN_HATCH[0]));
        // Eleven H3O entries need more rows in a narrow strip.
        assert!(legend(&H3O, 300).height() > legend(&H3O, 1500).height());

        let grid = CartesianGrid::paper(0.4).unwrap();
        let mut vol = LabelVolume::filled(grid.dims(), 0);
        vol.set([40, 32, 3], 4); // (3.4, 0.2, -0.6): ahead
        vol.set([20, 32, 3], 1); // (-4.6, 0.2, -0.6): behind
        let body_h = 512 + FOOTER_PX;
        let grey = Rgb([128; 3]);
        let (ahead, behind) = (
            blend(QUADOCC.palette[4], [58; 3], 0.6),
            blend(QUADOCC.palette[1], [58; 3], 0.6),
        );
        let where_is = |img: &RgbImage, c: [u8; 3]| {
            let at: Vec<(u32, u32)> = img
                .enumerate_pixels()
                .filter(|p| p.2.0 == c)
                .map(|p| (p.0, p.1))
                .collect();
            assert!(!at.is_empty(), "{c:?} not drawn");
            let n = at.len() as f64;
            let mean =
                |f: fn(&(u32, u32)) -> u32| at.iter().map(|p| f64::from(f(p))).sum::<f64>() / n;
            (mean(|p| p.0), mean(|p| p.1))
        };

        // A 2:1 full sphere sits beside the map in one row, forward in its middle.
        let er = Equirect::full_sphere(1024, 512).unwrap();
        let img = prediction_picture(
            &RgbImage::from_pixel(1024, 512, grey),
            &vol,
            &grid,
            &er,
            &QUADOCC,
            "prediction",
        );
        assert_eq!(img.width(), 512 + SEPARATOR_PX + 2 * body_h);
        let legend_h = legend(&QUADOCC, img.width()).height();
        assert_eq!(img.height(), HEADER_PX + body_h + legend_h);
        let map_block = px(&img, (63 - 32) * 8 + 4, HEADER_PX + (63 - 40) * 8 + 4);
        assert_eq!(map_block, QUADOCC.palette[4]);
        // Pixel centres average to the dot's centre minus half a pixel.
        let az_ahead = -(0.2f64).atan2(3.4) / std::f64::consts::TAU;
        let want = f64::from(512 + SEPARATOR_PX + body_h) + az_ahead * f64::from(2 * body_h);
        let (x, _) = where_is(&img, ahead);
        assert!((x + 0.5 - want).abs() < 1.0, "{x} {want}");

        // The 6:1 QuadOcc unwrap: front half over back half, each half the map's height.
        let er = Equirect::panorama(1440, 240, [-50f64.to_radians(), 10f64.to_radians()]).unwrap();
        let pano = RgbImage::from_pixel(1440, 240, grey);
        let img = prediction_picture(&pano, &vol, &grid, &er, &QUADOCC, "GROUND TRUTH");
        let row_h = (body_h - SEPARATOR_PX) / 2;
        let half_w = 6 * row_h - 3 * row_h;
        assert_eq!(img.width(), 512 + SEPARATOR_PX + half_w);
        assert_eq!(
            img.height(),
            HEADER_PX + body_h + legend(&QUADOCC, img.width()).height()
        );
        // Forward is column W/2 - W/4 of the front row; straight behind (u = 0) is column
        // W - 3W/4 of the back row (W = 6 row_h), and this voxel is a little left of it.
        let (pano_w, x0) = (6 * row_h, 512 + SEPARATOR_PX);
        let want = f64::from(x0 + pano_w / 2 - pano_w / 4) + az_ahead * f64::from(pano_w);
        let (x, y) = where_is(&img, ahead);
        assert!((x + 0.5 - want).abs() < 1.0, "{x} {want}");
        assert!(y < f64::from(HEADER_PX + row_h), "{y}");
        let u_behind = (0.2f64).atan2(4.6) / std::f64::consts::TAU * f64::from(pano_w);
        let want = f64::from(x0 + pano_w - (pano_w / 4 + pano_w / 2)) + u_behind;
        let (x, y) = where_is(&img, behind);
        assert!((x + 0.5 - want).abs() < 1.0, "{x} {want}");
        assert!(y > f64::from(HEADER_PX + row_h + SEPARATOR_PX), "{y}");
    }

    /// Renders frame 0 of a dataset sequence (`ONEOCC_PIC_SEQ`, default `data/h3o/seq_0000`;
    /// H3O or QuadOcc after `oneocc gt`) to `/tmp/pic_demo.png` for a look by eye:
    /// `ONEOCC_PIC_SEQ=... cargo test --release -p oneocc picture -- --ignored`.
    #[test]
    #[ignore = "needs a simulated dataset with ground truth"]
    fn render_a_dataset_frame() {
        use std::path::PathBuf;
        let dir = PathBuf::from(
            std::env::var("ONEOCC_PIC_SEQ").unwrap_or_else(|_| "../../data/h3o/seq_0000".into()),
        );
        let meta = sim::dataset::SequenceMeta::load(&dir).unwrap();
        let (pano, labels, classes) = match meta.preset.as_str() {
            "h3o" => ("panorama_rgb", "occupancy_gt", &H3O),
            _ => ("images_unfold", "labels", &QUADOCC),
        };
        let frame = std::env::var("ONEOCC_PIC_FRAME").unwrap_or_else(|_| "000000".into());
        let pano = crate::io::read_rgb(&dir.join(pano).join(format!("{frame}.png"))).unwrap();
        let bytes = std::fs::read(dir.join(labels).join(format!("{frame}.npy"))).unwrap();
        let vol = voxel::npy::read_label_volume(&bytes).unwrap();
        let [w, h] = meta.image_size;
        let er = Equirect::panorama(w, h, meta.elevation).unwrap();
        let img = prediction_picture(&pano, &vol, &meta.grid, &er, classes, "GROUND TRUTH");
        crate::io::write_png(std::path::Path::new("/tmp/pic_demo.png"), &img).unwrap();
    }
}
