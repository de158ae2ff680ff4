//! The material library behind `GET /api/v1/materials` and material names in render requests. PLUG-IN POINT: the
//! shared crate's library implements [`MaterialLibrary`]; the render backend resolves names to spectra itself.

use serde_json::{json, Value};

pub trait MaterialLibrary: Send + Sync + 'static {
    /// The library as JSON for `GET /api/v1/materials` (an object with a `materials` array).
    fn list_json(&self) -> Value;
    /// Whether `name` can be used in a request's `materials.points[].material`.
    fn contains(&self, name: &str) -> bool;
    /// Whether library material `name` has the air's index of refraction (1) in every band, so that no ray bends
    /// at it; unknown or unsure: false.
    fn has_air_index(&self, _name: &str) -> bool {
        false
    }
}

/// A fixed list of named materials with arbitrary JSON descriptions.
#[derive(Debug, Clone, Default)]
pub struct StaticMaterialLibrary {
    entries: Vec<(String, Value)>,
}

impl StaticMaterialLibrary {
    pub fn new(entries: Vec<(String, Value)>) -> Self {
        StaticMaterialLibrary { entries }
    }
}

impl MaterialLibrary for StaticMaterialLibrary {
    fn list_json(&self) -> Value {
        let materials: Vec<Value> = self
            .entries
            .iter()
            .map(|(name, desc)| {
                let mut v = json!({ "name": name });
                if let (Some(obj), Value::Object(extra)) = (v.as_object_mut(), desc) {
                    for (k, x) in extra {
                        obj.entry(k.clone()).or_insert_with(|| x.clone());
                    }
                }
                v
            })
            .collect();
        json!({ "materials": materials })
    }

    fn contains(&self, name: &str) -> bool {
        self.entries.iter().any(|(n, _)| n == name)
    }
}

/// The shared crate's material library plus the materials the built-in presets add: what `GET /api/v1/materials`
/// lists and what names in render requests resolve to.
#[derive(Debug, Clone)]
pub struct OpticsLibrary {
    materials: Vec<spectravol_shared::material::Material>,
}

impl Default for OpticsLibrary {
    fn default() -> Self {
        let mut materials = spectravol_shared::material::library().to_vec();
        materials.extend(spectravol_shared::presets::extra_materials());
        OpticsLibrary { materials }
    }
}

impl OpticsLibrary {
    pub fn get(&self, name: &str) -> Option<&spectravol_shared::material::Material> {
        self.materials.iter().find(|m| m.name == name)
    }
}

impl MaterialLibrary for OpticsLibrary {
    fn list_json(&self) -> Value {
        let grid = spectravol_shared::spectrum::WavelengthGrid::paper();
        let centres: Vec<f64> = grid.centers().collect();
        let materials: Vec<Value> = self
            .materials
            .iter()
            .map(|m| {
                let s = m.on_grid(&grid);
                json!({
                    "name": m.name,
                    "source": m.source,
                    "dispersive": m.is_dispersive(),
                    "ior_model": m.ior,
                    "k": s.k.values(),
                    "s": s.s.values(),
                    "ior": s.ior.values(),
                })
            })
            .collect();
        json!({
            "units": {"k": "1/mm", "s": "1/mm", "wavelength": "nm"},
            "bands_nm": centres,
            "materials": materials,
        })
    }

    fn has_air_index(&self, name: &str) -> bool {
        self.get(name).is_some_and(
            |m| matches!(m.ior, spectravol_shared::material::IndexOfRefraction::Constant(n) if (n - 1.0).abs() <= 1e-6),
        )
    }

    fn contains(&self, name: &str) -> bool {
        self.get(name).is_some()
    }
}
