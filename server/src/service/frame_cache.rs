//! The frame cache: encoded frames of identical requests, least recently used first out, bounded by bytes.
//!
//! A frame's [`FrameKey`] is the fully resolved [`RenderJob`] (dataset defaults applied, so a request that names
//! the dataset's default transfer function and one that leaves it out are the same frame), the dataset's
//! [`ContentId::version`] and the encoding. The key's hash is the response's strong `ETag`; the hasher is keyed
//! at random per process, so tags from an earlier process (whose renderer or datasets may differ) never match.
//! Frames of a dataset are purged when its voxels leave the store (deletion, eviction), and a frame is stored
//! only while the content it was rendered from is still current ([`DatasetStore::is_current`]).

use crate::service::datasets::{ContentId, DatasetStore};
use crate::service::job::RenderJob;
use crate::service::request::{CameraSpec, FrameEncoding};
use axum::body::Bytes;
use lru::LruCache;
use serde::Serialize;
use std::hash::{BuildHasher, RandomState};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// Bytes charged per entry on top of its key and body (the LRU node, the header strings).
const ENTRY_OVERHEAD: u64 = 256;

/// What makes two frames the same.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct FrameKey {
    pub dataset: String,
    pub content: u64,
    /// The job (all but the dataset id) and the encoding as canonical JSON.
    canonical: String,
}

/// Every field of the job that decides the image, by reference; the destructuring in [`FrameKey::new`] makes a
/// new `RenderJob` field a compile error here until it is added.
#[derive(Serialize)]
struct Canonical<'a> {
    width: u32,
    height: u32,
    camera: &'a CameraSpec,
    fov_deg: f32,
    orthographic: bool,
    mode: crate::service::request::RenderMode,
    step: f32,
    step_mm: f32,
    bands: u32,
    renderer: crate::service::request::RendererChoice,
    shading: bool,
    gradient: crate::service::request::GradientMethod,
    precomputed_gradients: bool,
    transfer_function: &'a crate::service::request::TransferFunctionSpec,
    materials: &'a Option<crate::service::request::MaterialsSpec>,
    materials_source: Option<crate::service::derived::MaterialsSource>,
    background: &'a crate::service::request::Background,
    max_reflections: u32,
    dispersion_tolerance: f32,
    km_sampling: crate::service::request::KmSampling,
    km_composition: crate::service::request::KmComposition,
    filtering: crate::service::request::Filtering,
    style: crate::service::request::RenderStyle,
    isosurfaces: &'a [crate::service::request::IsosurfaceSpec],
    lighting: &'a crate::service::request::LightingSpec,
    encoding: FrameEncoding,
}

impl FrameKey {
    pub fn new(job: &RenderJob, encoding: FrameEncoding, content: ContentId) -> Result<FrameKey, String> {
        let RenderJob {
            dataset,
            width,
            height,
            camera,
            fov_deg,
            orthographic,
            mode,
            step,
            step_mm,
            bands,
            renderer,
            shading,
            gradient,
            precomputed_gradients,
            transfer_function,
            materials,
            materials_source,
            background,
            max_reflections,
            dispersion_tolerance,
            km_sampling,
            km_composition,
            filtering,
            style,
            isosurfaces,
            lighting,
            // A server-wide limit: the same for every frame a cache holds.
            max_steps: _,
            progress: _,
        } = job;
        // The resolved field of view and projection stand for the camera's optional ones.
        let mut camera = camera.clone();
        match &mut camera {
            CameraSpec::Orbit(c) => (c.fov_deg, c.orthographic) = (None, false),
            CameraSpec::LookAt(c) => (c.fov_deg, c.orthographic) = (None, false),
        }
        let canonical = serde_json::to_string(&Canonical {
            width: *width,
            height: *height,
            camera: &camera,
            fov_deg: *fov_deg,
            orthographic: *orthographic,
            mode: *mode,
            step: *step,
            step_mm: *step_mm,
            bands: *bands,
            renderer: *renderer,
            shading: *shading,
            gradient: *gradient,
            precomputed_gradients: *precomputed_gradients,
            transfer_function,
            materials,
            materials_source: *materials_source,
            background,
            max_reflections: *max_reflections,
            dispersion_tolerance: *dispersion_tolerance,
            km_sampling: *km_sampling,
            km_composition: *km_composition,
            filtering: *filtering,
            style: *style,
            isosurfaces,
            lighting,
            encoding,
        })
        .map_err(|e| format!("frame key: {e}"))?;
        Ok(FrameKey {
            dataset: dataset.clone(),
            content: content.version,
            canonical,
        })
    }

    fn bytes(&self) -> u64 {
        (self.dataset.len() + self.canonical.len()) as u64
    }
}

/// An encoded frame and the headers it was first served with.
#[derive(Debug, Clone, PartialEq)]
pub struct CachedFrame {
    pub body: Bytes,
    pub content_type: &'static str,
    pub render_ms: f64,
    pub encode_ms: f64,
    /// Adapter name, or `cpu` (`X-Renderer`).
    pub renderer: String,
    /// `X-Settings` as JSON.
    pub settings: String,
}

impl CachedFrame {
    fn bytes(&self) -> u64 {
        (self.body.len() + self.renderer.len() + self.settings.len()) as u64
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FrameCacheStats {
    pub entries: usize,
    pub bytes: u64,
    pub budget_bytes: u64,
    pub hits: u64,
    pub misses: u64,
}

struct Inner {
    lru: LruCache<FrameKey, Arc<CachedFrame>>,
    bytes: u64,
}

/// Thread-safe; shared by the handlers. A budget of 0 stores nothing (ETags and `304`s still work).
pub struct FrameCache {
    inner: Mutex<Inner>,
    budget_bytes: u64,
    /// Two independently keyed hashers: 128 bits of ETag.
    etag_keys: [RandomState; 2],
    hits: AtomicU64,
    misses: AtomicU64,
}

fn entry_bytes(key: &FrameKey, frame: &CachedFrame) -> u64 {
    key.bytes() + frame.bytes() + ENTRY_OVERHEAD
}

impl FrameCache {
    pub fn new(budget_bytes: u64) -> Self {
        FrameCache {
            inner: Mutex::new(Inner {
                lru: LruCache::unbounded(),
                bytes: 0,
            }),
            budget_bytes,
            etag_keys: [RandomState::new(), RandomState::new()],
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    /// A cache whose frames of a dataset go when `store` drops that dataset's voxels.
    pub fn attached_to(store: &DatasetStore, budget_bytes: u64) -> Arc<Self> {
        let cache = Arc::new(Self::new(budget_bytes));
        // Weak, so the store's listener does not keep a dropped cache alive.
        let weak = Arc::downgrade(&cache);
        store.on_drop(Arc::new(move |id| {
            if let Some(cache) = weak.upgrade() {
                let n = cache.purge_dataset(id);
                if n > 0 {
                    tracing::debug!(dataset = id, frames = n, "purged cached frames");
                }
            }
        }));
        cache
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // Every update keeps `bytes` equal to the entries' sum before it returns; a panic in between cannot
        // happen in these few lines, so a poisoned lock is safe to keep using.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The strong entity tag of `key`'s frame, quoted.
    pub fn etag(&self, key: &FrameKey) -> String {
        let [a, b] = self.etag_keys.each_ref().map(|k| k.hash_one(key));
        format!("\"{a:016x}{b:016x}\"")
    }

    /// The frame of `key`, now the most recently used.
    pub fn get(&self, key: &FrameKey) -> Option<Arc<CachedFrame>> {
        let found = self.lock().lru.get(key).cloned();
        let counter = if found.is_some() { &self.hits } else { &self.misses };
        counter.fetch_add(1, Ordering::Relaxed);
        found
    }

    /// Stores `frame` under `key` if `still_current()` holds (checked under the cache's lock, so a purge that
    /// follows the content's change cannot be overtaken), evicting least recently used frames to the budget.
    /// A frame larger than the whole budget is not stored. `still_current` must not touch the cache.
    pub fn insert(&self, key: FrameKey, frame: Arc<CachedFrame>, still_current: impl FnOnce() -> bool) -> bool {
        let size = entry_bytes(&key, &frame);
        if size > self.budget_bytes {
            return false;
        }
        let mut inner = self.lock();
        if !still_current() {
            return false;
        }
        if let Some((old_key, old)) = inner.lru.push(key, frame) {
            inner.bytes = inner.bytes.saturating_sub(entry_bytes(&old_key, &old));
        }
        inner.bytes += size;
        while inner.bytes > self.budget_bytes {
            let Some((k, v)) = inner.lru.pop_lru() else { break };
            inner.bytes = inner.bytes.saturating_sub(entry_bytes(&k, &v));
        }
        true
    }

    /// Drops every frame of dataset `id`; returns how many.
    pub fn purge_dataset(&self, id: &str) -> usize {
        let mut inner = self.lock();
        let keys: Vec<FrameKey> = inner
            .lru
            .iter()
            .filter(|(k, _)| k.dataset == id)
            .map(|(k, _)| k.clone())
            .collect();
        for k in &keys {
            if let Some(v) = inner.lru.pop(k) {
                inner.bytes = inner.bytes.saturating_sub(entry_bytes(k, &v));
            }
        }
        keys.len()
    }

    pub fn stats(&self) -> FrameCacheStats {
        let inner = self.lock();
        FrameCacheStats {
            entries: inner.lru.len(),
            bytes: inner.bytes,
            budget_bytes: self.budget_bytes,
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(dataset: &str, n: u32) -> FrameKey {
        FrameKey {
            dataset: dataset.into(),
            content: 1,
            canonical: format!("{{\"n\":{n}}}"),
        }
    }

    fn frame(bytes: usize) -> Arc<CachedFrame> {
        Arc::new(CachedFrame {
            body: Bytes::from(vec![0u8; bytes]),
            content_type: "image/png",
            render_ms: 1.0,
            encode_ms: 1.0,
            renderer: "cpu".into(),
            settings: "{}".into(),
        })
    }

    #[test]
    fn bounded_by_bytes_least_recently_used_first() {
        let one = entry_bytes(&key("a", 1), &frame(1000));
        let cache = FrameCache::new(3 * one);
        for n in 0..3 {
            assert!(cache.insert(key("a", n), frame(1000), || true));
        }
        assert_eq!(cache.stats().bytes, 3 * one);
        // Touch 0, so 1 is the least recently used and goes first.
        assert!(cache.get(&key("a", 0)).is_some());
        assert!(cache.insert(key("a", 3), frame(1000), || true));
        assert!(cache.get(&key("a", 1)).is_none());
        assert!(cache.get(&key("a", 0)).is_some());
        let s = cache.stats();
        assert_eq!((s.entries, s.bytes, s.hits, s.misses), (3, 3 * one, 2, 1));
        // Larger than the whole budget: not stored, nothing evicted.
        assert!(!cache.insert(key("a", 9), frame(4000), || true));
        assert_eq!(cache.stats().entries, 3);
        // Replacing an entry does not count it twice.
        assert!(cache.insert(key("a", 0), frame(1000), || true));
        assert_eq!(cache.stats().bytes, 3 * one);
    }

    #[test]
    fn purge_and_stale_inserts() {
        let cache = FrameCache::new(1 << 20);
        cache.insert(key("a", 1), frame(10), || true);
        cache.insert(key("b", 1), frame(10), || true);
        cache.insert(key("a", 2), frame(10), || true);
        assert_eq!(cache.purge_dataset("a"), 2);
        let s = cache.stats();
        assert_eq!((s.entries, s.bytes), (1, entry_bytes(&key("b", 1), &frame(10))));
        assert!(!cache.insert(key("a", 1), frame(10), || false));
        assert_eq!(cache.stats().entries, 1);
        // A zero budget stores nothing.
        let off = FrameCache::new(0);
        assert!(!off.insert(key("a", 1), frame(1), || true));
        assert_eq!(off.stats().entries, 0);
    }

    #[test]
    fn etags_are_strong_distinct_and_per_process_keyed() {
        let cache = FrameCache::new(0);
        let (a, b) = (cache.etag(&key("a", 1)), cache.etag(&key("a", 2)));
        assert_ne!(a, b);
        assert_eq!(a, cache.etag(&key("a", 1)));
        assert!(a.starts_with('"') && a.ends_with('"') && a.len() == 34, "{a}");
        let mut other_content = key("a", 1);
        other_content.content = 2;
        assert_ne!(a, cache.etag(&other_content));
        // Another cache (another process, in effect) tags the same key differently.
        assert_ne!(a, FrameCache::new(0).etag(&key("a", 1)));
    }
}
