//! The debris catalogue: materials and kinds of debris, read from `catalogue.toml`.

use std::collections::BTreeMap;
use std::path::Path;

use rand::Rng;
use serde::{Deserialize, Serialize};

/// A material: density and friction coefficient.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// kg/m³.
    pub density_kg_m3: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
}

/// The ground's surface.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Ground {
    /// Coulomb friction coefficient.
    pub friction: f64,
}

/// The geometry a kind is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeKind {
    /// A cuboid `[length, width, height]`.
    Box,
    /// A solid cylinder `[length, radius, -]` along x.
    Cylinder,
    /// A tube `[length, outer radius, wall]` along x.
    Tube,
    /// Three deck boards on three stringers, `[length, width, height]`.
    Pallet,
    /// Two walls and a top, `[length, width, height]`.
    Barrier,
    /// Three chords in a triangle, `[length, chord spacing, chord radius]`.
    Truss,
}

/// One kind of debris.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Kind {
    /// Its name.
    pub name: String,
    /// Its geometry.
    pub shape: ShapeKind,
    /// A key of [`Catalogue::materials`].
    pub material: String,
    /// Smallest size per axis.
    pub size_min: [f64; 3],
    /// Largest size per axis.
    pub size_max: [f64; 3],
}

/// The catalogue.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Catalogue {
    /// Materials by name.
    pub materials: BTreeMap<String, Material>,
    /// The ground.
    pub ground: Ground,
    /// Kinds of debris.
    pub kinds: Vec<Kind>,
}

/// The lightest and heaviest object the simulator makes, kg.
pub const MASS_RANGE_KG: (f64, f64) = (1.0, 20.0);

/// Thickness of a barrier's walls, m.
pub const BARRIER_WALL_M: f64 = 0.012;

impl Catalogue {
    /// The catalogue shipped with the simulator.
    pub fn builtin() -> Self {
        Self::parse(include_str!("../catalogue.toml")).expect("the shipped catalogue is valid")
    }

    /// Loads a catalogue file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// Parses and checks catalogue text.
    pub fn parse(text: &str) -> anyhow::Result<Self> {
        let c: Catalogue = toml::from_str(text)?;
        for k in &c.kinds {
            anyhow::ensure!(
                c.materials.contains_key(&k.material),
                "kind {}: unknown material '{}'",
                k.name,
                k.material
            );
            for a in 0..3 {
                anyhow::ensure!(
                    k.size_min[a] <= k.size_max[a] && k.size_min[a] >= 0.0,
                    "kind {}: size_min must be within 0..=size_max",
                    k.name
                );
            }
        }
        anyhow::ensure!(!c.kinds.is_empty(), "the catalogue has no kinds");
        Ok(c)
    }

    /// Draws an object of `kind` whose mass is within [`MASS_RANGE_KG`].
    pub fn draw(&self, kind: &Kind, rng: &mut impl Rng) -> Option<Item> {
        let material = self.materials[&kind.material];
        for _ in 0..100 {
            let size: [f64; 3] = std::array::from_fn(|a| {
                let (lo, hi) = (kind.size_min[a], kind.size_max[a]);
                if hi > lo {
                    rng.random_range(lo..=hi)
                } else {
                    lo
                }
            });
            let item = Item {
                kind: kind.name.clone(),
                shape: kind.shape,
                material: kind.material.clone(),
                size,
                density_kg_m3: material.density_kg_m3,
                friction: material.friction,
            };
            let m = item.mass_kg();
            if (MASS_RANGE_KG.0..=MASS_RANGE_KG.1).contains(&m) {
                return Some(item);
            }
        }
        None
    }
}

/// One drawn object, before it is placed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Item {
    /// The kind's name.
    pub kind: String,
    /// Its geometry.
    pub shape: ShapeKind,
    /// Its material's name.
    pub material: String,
    /// Its size (see [`ShapeKind`]).
    pub size: [f64; 3],
    /// kg/m³.
    pub density_kg_m3: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
}

impl Item {
    /// Solid volume, m³.
    pub fn volume_m3(&self) -> f64 {
        let [l, b, c] = self.size;
        let pi = std::f64::consts::PI;
        match self.shape {
            ShapeKind::Box => l * b * c,
            ShapeKind::Cylinder => pi * b * b * l,
            ShapeKind::Tube => pi * (b * b - (b - c).max(0.0).powi(2)) * l,
            ShapeKind::Pallet => pallet_parts(self.size)
                .iter()
                .map(|(h, _)| 8.0 * h[0] * h[1] * h[2])
                .sum(),
            ShapeKind::Barrier => barrier_parts(self.size)
                .iter()
                .map(|(h, _)| 8.0 * h[0] * h[1] * h[2])
                .sum(),
            ShapeKind::Truss => 3.0 * pi * c * c * l,
        }
    }

    /// Mass, kg.
    pub fn mass_kg(&self) -> f64 {
        self.volume_m3() * self.density_kg_m3
    }
}

/// A pallet's boards: (half extents, centre offset), in the object's frame (centre of its
/// bounding box at the origin).
pub fn pallet_parts([l, w, h]: [f64; 3]) -> Vec<([f64; 3], [f64; 3])> {
    let deck_t = 0.022;
    let board_w = w / 5.0;
    let stringer_w = 0.05;
    let stringer_h = h - deck_t;
    let mut parts = Vec::new();
    for i in 0..3 {
        let y = (i as f64 - 1.0) * (w - board_w) / 2.0;
        parts.push((
            [l / 2.0, board_w / 2.0, deck_t / 2.0],
            [0.0, y, h / 2.0 - deck_t / 2.0],
        ));
    }
    for i in 0..3 {
        let x = (i as f64 - 1.0) * (l - stringer_w) / 2.0;
        parts.push((
            [stringer_w / 2.0, w / 2.0, stringer_h / 2.0],
            [x, 0.0, -h / 2.0 + stringer_h / 2.0],
        ));
    }
    parts
}

/// A barrier's walls and top: (half extents, centre offset).
pub fn barrier_parts([l, w, h]: [f64; 3]) -> Vec<([f64; 3], [f64; 3])> {
    let t = BARRIER_WALL_M;
    vec![
        ([l / 2.0, t / 2.0, h / 2.0], [0.0, -(w - t) / 2.0, 0.0]),
        ([l / 2.0, t / 2.0, h / 2.0], [0.0, (w - t) / 2.0, 0.0]),
        (
            [l / 2.0, (w - 2.0 * t) / 2.0, t / 2.0],
            [0.0, 0.0, (h - t) / 2.0],
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn every_kind_draws_within_the_mass_range() {
        let c = Catalogue::builtin();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for k in &c.kinds {
            for _ in 0..20 {
                let item = c
                    .draw(k, &mut rng)
                    .unwrap_or_else(|| panic!("{} cannot be drawn in 1..=20 kg", k.name));
                let m = item.mass_kg();
                assert!((1.0..=20.0).contains(&m), "{}: {m} kg", k.name);
            }
        }
    }

    #[test]
    fn a_bad_catalogue_is_refused() {
        let e = Catalogue::parse("[materials]\n[ground]\nfriction = 0.5\n[[kinds]]\nname = \"x\"\nshape = \"box\"\nmaterial = \"nope\"\nsize_min = [1,1,1]\nsize_max = [1,1,1]\n")
            .unwrap_err();
        assert!(e.to_string().contains("unknown material"), "{e}");
    }
}
