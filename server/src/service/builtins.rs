//! Built-in datasets, generated at start-up. PLUG-IN POINT: [`builtin_datasets`] returns the shared crate's
//! generators for `cube`, `refractive-cube`, `head` and `convection` once they exist.

use crate::service::datasets::{DatasetStore, Generator};

/// A built-in dataset: its id and the generator that (re)creates it.
pub struct BuiltinSpec {
    pub id: &'static str,
    pub generator: Generator,
}

/// The built-in datasets of this build (none until the shared crate's generators are plugged in).
pub fn builtin_datasets() -> Vec<BuiltinSpec> {
    Vec::new()
}

/// Registers each built-in; one failing generator is logged and skipped so the service still starts.
pub fn register_builtins(store: &DatasetStore, specs: Vec<BuiltinSpec>) -> usize {
    let mut ok = 0;
    for spec in specs {
        let started = std::time::Instant::now();
        match store.register_builtin(spec.id, spec.generator) {
            Ok(meta) => {
                ok += 1;
                tracing::info!(dataset = spec.id, dims = ?meta.dims, ms = started.elapsed().as_millis() as u64,
                    "generated built-in dataset");
            }
            Err(e) => tracing::error!(dataset = spec.id, "built-in dataset unavailable: {e}"),
        }
    }
    ok
}
