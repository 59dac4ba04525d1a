//! The simulator's semantic classes and their two taxonomies.
//!
//! Every surface of the world carries a [`SimClass`]. The datasets store H3O ids (the
//! `voxel::H3O` class set: 1 road, 2 sidewalk, 3 building, 4 vegetation, 5 car, 6 truck,
//! 7 bus, 8 two-wheeler, 9 person, 10 pole; 0 = none / sky) or QuadOcc ids (`voxel::QUADOCC`:
//! 1 vehicle, 2 pedestrian, 3 road, 4 building, 5 vegetation, 6 terrain).
//!
//! The documented remaps (H3O has no terrain class; QuadOcc has no sidewalk or pole):
//!
//! | sim class   | H3O id           | QuadOcc id     |
//! |-------------|------------------|----------------|
//! | road        | 1 road           | 3 road         |
//! | sidewalk    | 2 sidewalk       | 3 road         |
//! | building    | 3 building       | 4 building     |
//! | vegetation  | 4 vegetation     | 5 vegetation   |
//! | terrain     | 4 vegetation     | 6 terrain      |
//! | car         | 5 car            | 1 vehicle      |
//! | truck       | 6 truck          | 1 vehicle      |
//! | bus         | 7 bus            | 1 vehicle      |
//! | two-wheeler | 8 two-wheeler    | 1 vehicle      |
//! | person      | 9 person         | 2 pedestrian   |
//! | pole        | 10 pole          | 4 building     |
//!
//! Terrain goes to H3O vegetation as in Cityscapes' "nature" group; the QuadOcc remap of H3O
//! ids ([`h3o_to_quadocc`]) therefore cannot recover terrain and maps H3O vegetation to
//! QuadOcc vegetation.

/// A semantic class of the simulated world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum SimClass {
    /// Drivable asphalt.
    Road = 1,
    /// Paved walkway beside the road.
    Sidewalk = 2,
    /// Building walls and roofs.
    Building = 3,
    /// Tree crowns and trunks, bushes.
    Vegetation = 4,
    /// Unpaved ground (grass, soil).
    Terrain = 5,
    /// Passenger car.
    Car = 6,
    /// Truck.
    Truck = 7,
    /// Bus.
    Bus = 8,
    /// Bicycle or motorbike with its rider.
    TwoWheeler = 9,
    /// Walking person.
    Person = 10,
    /// Street-light or sign pole.
    Pole = 11,
}

/// A label taxonomy the datasets are written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Taxonomy {
    /// Human360Occ ids (`voxel::H3O`).
    H3o,
    /// QuadOcc ids (`voxel::QUADOCC`).
    QuadOcc,
}

impl Taxonomy {
    /// The `voxel` class set of this taxonomy.
    pub fn class_set(self) -> &'static voxel::ClassSet {
        match self {
            Self::H3o => &voxel::H3O,
            Self::QuadOcc => &voxel::QUADOCC,
        }
    }

    /// Number of classes `C` (labels `1..=C`).
    pub fn n_classes(self) -> usize {
        self.class_set().len() - 1
    }

    /// Whether label `id` of this taxonomy is a dynamic (movable) class: H3O car, truck, bus,
    /// two-wheeler, person; QuadOcc vehicle, pedestrian.
    pub fn is_dynamic(self, id: u8) -> bool {
        match self {
            Self::H3o => (5..=9).contains(&id),
            Self::QuadOcc => id == 1 || id == 2,
        }
    }
}

impl SimClass {
    /// All classes, in id order.
    pub const ALL: [SimClass; 11] = [
        Self::Road,
        Self::Sidewalk,
        Self::Building,
        Self::Vegetation,
        Self::Terrain,
        Self::Car,
        Self::Truck,
        Self::Bus,
        Self::TwoWheeler,
        Self::Person,
        Self::Pole,
    ];

    /// The label of this class in `taxonomy` (the table in the module docs).
    pub fn id(self, taxonomy: Taxonomy) -> u8 {
        match taxonomy {
            Taxonomy::H3o => self.h3o_id(),
            Taxonomy::QuadOcc => self.quadocc_id(),
        }
    }

    /// H3O id (module docs).
    pub fn h3o_id(self) -> u8 {
        match self {
            Self::Road => 1,
            Self::Sidewalk => 2,
            Self::Building => 3,
            Self::Vegetation | Self::Terrain => 4,
            Self::Car => 5,
            Self::Truck => 6,
            Self::Bus => 7,
            Self::TwoWheeler => 8,
            Self::Person => 9,
            Self::Pole => 10,
        }
    }

    /// QuadOcc id (module docs).
    pub fn quadocc_id(self) -> u8 {
        match self {
            Self::Car | Self::Truck | Self::Bus | Self::TwoWheeler => 1,
            Self::Person => 2,
            Self::Road | Self::Sidewalk => 3,
            Self::Building | Self::Pole => 4,
            Self::Vegetation => 5,
            Self::Terrain => 6,
        }
    }

    /// The class with internal code `code` (`SimClass as u8`), `None` for 0 or unknown codes.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code).checked_sub(1)?).copied()
    }

    /// Whether the class belongs to movable actors (vehicles and people).
    pub fn is_dynamic(self) -> bool {
        matches!(
            self,
            Self::Car | Self::Truck | Self::Bus | Self::TwoWheeler | Self::Person
        )
    }

    /// The H3O name used in `ground_truth/*.json` (`voxel::H3O.names`).
    pub fn h3o_name(self) -> &'static str {
        voxel::H3O.names[usize::from(self.h3o_id())]
    }
}

/// H3O id to QuadOcc id (0 stays 0, ids above 10 give `None`): the table in the module docs
/// read from its H3O column (vegetation, which also holds terrain, goes to vegetation).
pub fn h3o_to_quadocc(id: u8) -> Option<u8> {
    const MAP: [u8; 11] = [0, 3, 3, 4, 5, 1, 1, 1, 1, 2, 4];
    MAP.get(usize::from(id)).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remaps_agree_with_the_class_sets() {
        for c in SimClass::ALL {
            assert_eq!(SimClass::from_code(c as u8), Some(c));
            assert!(usize::from(c.h3o_id()) < voxel::H3O.len());
            assert!(usize::from(c.quadocc_id()) < voxel::QUADOCC.len());
            if c != SimClass::Terrain {
                assert_eq!(h3o_to_quadocc(c.h3o_id()), Some(c.quadocc_id()));
            }
            assert_eq!(c.is_dynamic(), Taxonomy::H3o.is_dynamic(c.h3o_id()));
            assert_eq!(c.is_dynamic(), Taxonomy::QuadOcc.is_dynamic(c.quadocc_id()));
        }
        assert_eq!(SimClass::Car.h3o_name(), "car");
        assert_eq!(SimClass::TwoWheeler.h3o_name(), "two-wheeler");
        assert_eq!(SimClass::from_code(0), None);
        assert_eq!(h3o_to_quadocc(11), None);
    }
}
