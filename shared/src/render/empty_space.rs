//! Empty-space skipping: which bricks of the volume a ray may jump over, for one classification (transfer function
//! or material map). The min/max grid is built once per dataset; classifying it is one table look-up per brick.
//!
//! A brick is empty when every table entry that a sample inside it can touch is exactly transparent. Samples are
//! linearly interpolated between table entries, so the entries touched by values in [min, max] are
//! floor(min * (n-1)) ..= ceil(max * (n-1)); skipping a brick is then exact, not an approximation: the skipped
//! samples would have contributed nothing.

use glam::{UVec3, Vec3, Vec3A};

use crate::volume::{MinMaxGrid, Volume};

/// The entries `first..=last` of a table of `entries` entries that linearly interpolated samples with values in
/// `[lo, hi]` (normalised) can touch.
pub fn entry_span(lo: f32, hi: f32, entries: usize) -> (usize, usize) {
    let top = (entries.max(2) - 1) as f32;
    let a = (lo.clamp(0.0, 1.0) * top).floor() as usize;
    let b = (hi.clamp(0.0, 1.0) * top).ceil() as usize;
    (a.min(b), b.max(a))
}

/// Per-brick emptiness for one classification, in world space.
#[derive(Debug, Clone, PartialEq)]
pub struct EmptySpaceGrid {
    /// Voxels per brick side.
    pub brick: u32,
    /// Bricks along each axis.
    pub bricks: [u32; 3],
    /// 1 where the brick is empty, row-major x fastest (u32 so the GPU can read the same buffer).
    empty: Vec<u32>,
    /// The same, one byte per brick, as the CPU's rays read it: four times denser in the cache.
    empty_bytes: Vec<u8>,
    /// Volume dimensions in voxels.
    pub dims: [u32; 3],
}

impl EmptySpaceGrid {
    /// Classifies `grid` with `range_is_transparent(lo, hi)`, called with each brick's normalised value range;
    /// [`entry_span`] turns it into the table entries its samples can touch.
    pub fn classify(grid: &MinMaxGrid, dims: [u32; 3], range_is_transparent: impl Fn(f32, f32) -> bool) -> Self {
        let empty = grid
            .ranges
            .iter()
            .map(|&[lo, hi]| u32::from(range_is_transparent(lo.min(hi), hi.max(lo))))
            .collect();
        Self::new(grid.brick, grid.bricks, empty, dims)
    }

    /// A grid of `bricks` bricks of `brick` voxels over a volume of `dims` voxels, `empty` per brick (row-major, x
    /// fastest; non-zero: empty).
    pub fn new(brick: u32, bricks: [u32; 3], empty: Vec<u32>, dims: [u32; 3]) -> Self {
        let empty_bytes = empty.iter().map(|&e| u8::from(e != 0)).collect();
        Self {
            brick,
            bricks,
            empty,
            empty_bytes,
            dims,
        }
    }

    /// 1 where the brick is empty, row-major x fastest: the buffer the GPU reads.
    pub fn empty(&self) -> &[u32] {
        &self.empty
    }

    /// The same as bytes, as the CPU's rays read it.
    pub(super) fn empty_bytes(&self) -> &[u8] {
        &self.empty_bytes
    }

    /// Nothing is skipped (for tests that compare with and without skipping).
    pub fn none(volume: &Volume) -> Self {
        Self::new(u32::MAX, [1, 1, 1], vec![0], volume.dims())
    }

    pub fn empty_fraction(&self) -> f64 {
        self.empty.iter().filter(|&&e| e != 0).count() as f64 / self.empty.len().max(1) as f64
    }

    /// The brick containing texture coordinate `p` ([0,1]^3), if it is empty.
    #[inline]
    pub fn empty_brick_at(&self, p: Vec3) -> Option<UVec3> {
        self.brick_at(p).and_then(|(b, empty)| empty.then_some(b))
    }

    /// The brick containing texture coordinate `p` and whether it is empty; `None` when nothing is skipped.
    #[inline]
    pub fn brick_at(&self, p: Vec3) -> Option<(UVec3, bool)> {
        if self.brick == u32::MAX {
            return None;
        }
        let q = Vec3A::from(p) * self.dims_f32();
        // SSE2 floor of the three lanes at once; a NaN coordinate reads as voxel 0 (`max` returns its second
        // operand), as the scalar floor did.
        let voxel = q.floor().max(Vec3A::ZERO);
        // For a power-of-two brick the reciprocal is exact, and so is the product: the same quotient without the
        // division's latency.
        let bricks = if self.brick.is_power_of_two() {
            voxel * (1.0 / self.brick as f32)
        } else {
            voxel / self.brick as f32
        };
        let b = bricks.as_uvec3().min(UVec3::from(self.bricks) - UVec3::ONE);
        let idx = (b.z * self.bricks[1] + b.y) * self.bricks[0] + b.x;
        Some((b, self.empty_bytes.get(idx as usize).copied().unwrap_or(0) != 0))
    }

    /// Ray parameter where a ray (in texture space: origin `o`, direction `d` per unit t) leaves brick `b`.
    #[inline]
    pub fn brick_exit(&self, b: UVec3, o: Vec3, d: Vec3) -> f32 {
        let dims = self.dims_f32();
        let size = self.brick as f32;
        let lo = Vec3A::from(b.as_vec3()) * size / dims;
        let hi = (Vec3A::from((b + UVec3::ONE).as_vec3()) * size / dims).min(Vec3A::ONE);
        let (o, d) = (Vec3A::from(o), Vec3A::from(d));
        // Per axis the face the ray leaves through (none where it runs parallel, or along a NaN), three lanes at once.
        let (ahead, behind) = (d.cmpgt(Vec3A::ZERO), d.cmplt(Vec3A::ZERO));
        let face = Vec3A::select(ahead, hi, lo);
        let t = Vec3A::select(ahead | behind, (face - o) / d, Vec3A::INFINITY);
        t.min_element()
    }

    #[inline(always)]
    fn dims_f32(&self) -> Vec3A {
        Vec3A::new(self.dims[0] as f32, self.dims[1] as f32, self.dims[2] as f32)
    }
}

/// Empty-space skipping along one ray (texture space `a + b t`): reads the grid once per brick the ray visits, not
/// once per sample, by remembering where the ray leaves the brick it last looked up. Exact like the per-sample test:
/// it only ever skips where the grid says empty. A probe it answers from memory lies in that brick (up to rounding
/// at the brick's face, where sampling is the conservative answer): an occupied brick is sampled; in an empty one
/// the caller has already jumped to the last segment that starts inside it, which must be sampled too.
#[derive(Debug, Clone, Copy)]
pub struct RaySkipper<'a> {
    grid: &'a EmptySpaceGrid,
    a: Vec3,
    b: Vec3,
    known_until: f32,
}

impl<'a> RaySkipper<'a> {
    pub fn new(grid: &'a EmptySpaceGrid, a: Vec3, b: Vec3) -> Self {
        Self {
            grid,
            a,
            b,
            known_until: f32::NEG_INFINITY,
        }
    }

    /// Where the brick this skipper looked up last ends: [`RaySkipper::empty_until`] answers `None` for any `t` before
    /// it without looking anything up (minus infinity before the first look-up).
    #[inline(always)]
    pub fn known_until(&self) -> f32 {
        self.known_until
    }

    /// When the ray point at `t` lies in an empty brick not met before: the ray parameter where the ray leaves
    /// that brick. `None`: sample at `t`.
    #[inline(always)]
    pub fn empty_until(&mut self, t: f32) -> Option<f32> {
        // Most probes land in the brick met last: answered without a call.
        if t < self.known_until {
            return None;
        }
        self.look_up(t)
    }

    /// [`RaySkipper::empty_until`] in a brick not met before.
    #[inline(never)]
    fn look_up(&mut self, t: f32) -> Option<f32> {
        match self.grid.brick_at(self.a + self.b * t) {
            None => {
                self.known_until = f32::INFINITY;
                None
            }
            Some((brick, empty)) => {
                let exit = self.grid.brick_exit(brick, self.a, self.b);
                self.known_until = exit;
                empty.then_some(exit)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-axis loop the SIMD lanes replaced.
    fn exit_per_axis(grid: &EmptySpaceGrid, b: UVec3, o: Vec3, d: Vec3) -> f32 {
        let dims = Vec3::new(grid.dims[0] as f32, grid.dims[1] as f32, grid.dims[2] as f32);
        let lo = b.as_vec3() * grid.brick as f32 / dims;
        let hi = ((b + UVec3::ONE).as_vec3() * grid.brick as f32 / dims).min(Vec3::ONE);
        let mut t_exit = f32::INFINITY;
        for axis in 0..3 {
            if d[axis] > 0.0 {
                t_exit = t_exit.min((hi[axis] - o[axis]) / d[axis]);
            } else if d[axis] < 0.0 {
                t_exit = t_exit.min((lo[axis] - o[axis]) / d[axis]);
            }
        }
        t_exit
    }

    #[test]
    fn brick_exit_is_the_per_axis_exit_for_every_direction() {
        let grid = EmptySpaceGrid::new(8, [3, 2, 5], vec![0; 30], [20, 16, 37]);
        let o = Vec3::new(0.41, 0.63, 0.2);
        let dirs = [
            Vec3::new(0.3, -0.2, 0.9),
            Vec3::new(-1.0, 0.0, 0.0),
            Vec3::new(0.0, 0.0, 1e-30),
            Vec3::new(0.0, -0.0, 0.0),
            Vec3::new(f32::NAN, 0.5, -0.5),
            Vec3::new(2.0, 3.0, -7.0),
        ];
        for d in dirs {
            let (b, _) = grid.brick_at(o).unwrap();
            let (got, want) = (grid.brick_exit(b, o, d), exit_per_axis(&grid, b, o, d));
            assert_eq!(got.to_bits(), want.to_bits(), "{d}: {got} against {want}");
        }
        // The last brick's far face is the volume's.
        let d = Vec3::new(0.0, 0.0, 1.0);
        let (b, _) = grid.brick_at(Vec3::new(0.5, 0.5, 0.99)).unwrap();
        assert_eq!(b.z, 4);
        assert_eq!(grid.brick_exit(b, Vec3::new(0.5, 0.5, 0.99), d), 1.0 - 0.99);
    }

    #[test]
    fn brick_at_reads_nan_and_far_coordinates_as_edge_bricks() {
        let empty = (0..30).map(|i| u32::from(i == 0 || i == 29)).collect();
        let grid = EmptySpaceGrid::new(8, [3, 2, 5], empty, [20, 16, 37]);
        assert_eq!(grid.brick_at(Vec3::splat(f32::NAN)), Some((UVec3::ZERO, true)));
        assert_eq!(grid.brick_at(Vec3::splat(-5.0)), Some((UVec3::ZERO, true)));
        assert_eq!(grid.brick_at(Vec3::splat(1e30)), Some((UVec3::new(2, 1, 4), true)));
        assert_eq!(
            grid.brick_at(Vec3::new(0.5, 0.5, 0.5)),
            Some((UVec3::new(1, 1, 2), false))
        );
    }
}
