//! The two class sets of the paper (H3O, QuadOcc), with palettes for pictures.

/// A semantic class set: names and colours indexed by label (0 = empty).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClassSet {
    /// Short name (`h3o`, `quadocc`).
    pub name: &'static str,
    /// Class names, index = label; `names[0]` is `empty`.
    pub names: &'static [&'static str],
    /// RGB colour per label (Cityscapes-style).
    pub palette: &'static [[u8; 3]],
}

impl ClassSet {
    /// Number of labels including empty (`C + 1`).
    pub fn len(&self) -> usize {
        self.names.len()
    }
    /// Never true.
    pub fn is_empty(&self) -> bool {
        false
    }
    /// The class set called `name` (`h3o` or `quadocc`).
    pub fn by_name(name: &str) -> Option<&'static ClassSet> {
        [&H3O, &QUADOCC].into_iter().find(|c| c.name == name)
    }
}

/// QuadOcc: empty, vehicle, pedestrian, road, building, vegetation, terrain.
pub const QUADOCC: ClassSet = ClassSet {
    name: "quadocc",
    names: &[
        "empty",
        "vehicle",
        "pedestrian",
        "road",
        "building",
        "vegetation",
        "terrain",
    ],
    palette: &[
        [0, 0, 0],
        [0, 0, 142],
        [220, 20, 60],
        [128, 64, 128],
        [70, 70, 70],
        [107, 142, 35],
        [152, 251, 152],
    ],
};

/// Human360Occ: empty, road, sidewalk, building, vegetation, car, truck, bus, two-wheeler,
/// person, pole.
pub const H3O: ClassSet = ClassSet {
    name: "h3o",
    names: &[
        "empty",
        "road",
        "sidewalk",
        "building",
        "vegetation",
        "car",
        "truck",
        "bus",
        "two-wheeler",
        "person",
        "pole",
    ],
    palette: &[
        [0, 0, 0],
        [128, 64, 128],
        [244, 35, 232],
        [70, 70, 70],
        [107, 142, 35],
        [0, 0, 142],
        [0, 0, 70],
        [0, 60, 100],
        [119, 11, 32],
        [220, 20, 60],
        [153, 153, 153],
    ],
};
