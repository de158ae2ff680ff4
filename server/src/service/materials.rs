//! The material library behind `GET /api/v1/materials` and material names in render requests. PLUG-IN POINT: the
//! shared crate's library implements [`MaterialLibrary`]; the render backend resolves names to spectra itself.

use serde_json::{json, Value};

pub trait MaterialLibrary: Send + Sync + 'static {
    /// The library as JSON for `GET /api/v1/materials` (an object with a `materials` array).
    fn list_json(&self) -> Value;
    /// Whether `name` can be used in a request's `materials.points[].material`.
    fn contains(&self, name: &str) -> bool;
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
