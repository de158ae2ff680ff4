//! The segments one straight ray marches (the `render` module's sampling convention), empty bricks skipped: the
//! walk the surface styles and shadow rays share.

use glam::Vec3;

use super::empty_space::RaySkipper;
use super::field::Field;
use super::scene::Scene;

/// After an empty-space jump to ray parameter `exit` (where the ray leaves an empty brick): the first of the `count`
/// segments of `dt` mm from `t0` whose back end lies beyond it, or `count` when none does.
#[inline(always)]
pub(crate) fn first_segment_after(exit: f32, t0: f32, dt: f32, count: u32) -> u32 {
    (((exit - t0) / dt).floor().max(0.0) as u32).min(count)
}

/// After an empty-space jump to ray parameter `exit`: the first of the `count` point samples at the midpoints of
/// segments of `dt` mm from `t0` that lies beyond it, or `count` when none does.
#[inline(always)]
pub(crate) fn first_midpoint_after(exit: f32, t0: f32, dt: f32, count: u32) -> u32 {
    (((exit - t0) / dt - 0.5).ceil().max(0.0) as u32).min(count)
}

/// One segment: from ray parameter `t_front`, `len` mm long, the field's value at each end.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Segment {
    pub t_front: f32,
    pub len: f32,
    pub s_front: f32,
    pub s_back: f32,
}

/// The segments of `dt` mm between the box entry `t0` and exit `t1` of the ray `a + b t` (texture space), each
/// field value sampled once; the last segment has its true length, and a jump over an empty brick lands on the
/// first segment whose back end leaves it.
pub(crate) struct Segments<'a, F: Field> {
    field: F,
    skipper: RaySkipper<'a>,
    a: Vec3,
    b: Vec3,
    t0: f32,
    dt: f32,
    count: u32,
    last_len: f32,
    i: u32,
    s_front: f32,
    cache: F::Cache,
}

impl<'a, F: Field> Segments<'a, F> {
    #[inline(always)]
    pub fn new(scene: &'a Scene, field: F, (a, b): (Vec3, Vec3), (t0, t1): (f32, f32), dt: f32) -> Self {
        let count = scene.segments_of(t0, t1, dt);
        let mut cache = F::Cache::default();
        Self {
            field,
            skipper: RaySkipper::new(&scene.empty_space, a, b),
            a,
            b,
            t0,
            dt,
            count,
            last_len: scene.last_segment_of(t0, t1, count, dt),
            i: 0,
            s_front: field.value_cached(a + b * t0, &mut cache),
            cache,
        }
    }
}

impl<F: Field> Iterator for Segments<'_, F> {
    type Item = Segment;

    #[inline(always)]
    fn next(&mut self) -> Option<Segment> {
        while self.i < self.count {
            let t_front = self.t0 + self.i as f32 * self.dt;
            if let Some(exit) = self.skipper.empty_until(t_front) {
                let next = first_segment_after(exit, self.t0, self.dt, self.count);
                if next > self.i {
                    self.i = next;
                    self.s_front = self
                        .field
                        .value_cached(self.a + self.b * (self.t0 + self.i as f32 * self.dt), &mut self.cache);
                    continue;
                }
            }
            let len = if self.i + 1 == self.count {
                self.last_len
            } else {
                self.dt
            };
            let s_back = self
                .field
                .value_cached(self.a + self.b * (t_front + len), &mut self.cache);
            let segment = Segment {
                t_front,
                len,
                s_front: self.s_front,
                s_back,
            };
            self.s_front = s_back;
            self.i += 1;
            return Some(segment);
        }
        None
    }
}
