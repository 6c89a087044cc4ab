//! A small open-addressing hash map from packed voxel coordinates to dense indices.
//!
//! Voxel downsampling and cloud clustering insert tens of thousands of keys per frame; a
//! flat table of `u64` keys with linear probing, cleared in place and reused from frame to
//! frame, avoids both the allocation and the SipHash cost of `std::collections::HashMap`.

use glam::{IVec3, Vec3};

const EMPTY: u64 = u64::MAX;
/// Bits per packed coordinate: ±2²⁰ cells, i.e. ±10 km at 1 cm voxels.
const BITS: u32 = 21;
const OFFSET: i32 = 1 << (BITS - 1);
const MASK: u64 = (1 << BITS) - 1;

/// ⌊x⌋ as an integer without a libm call (`f32::floor` is one on baseline x86-64, which
/// has no SSE4.1 rounding instruction, and it dominated voxelisation).
#[inline]
fn floor_i32(x: f32) -> i32 {
    let t = x as i32;
    t - ((x < t as f32) as i32)
}

/// Integer cell of `p` for cells of edge `1 / inv_size`.
#[inline]
pub fn cell_of(p: Vec3, inv_size: f32) -> IVec3 {
    let q = p * inv_size;
    IVec3::new(floor_i32(q.x), floor_i32(q.y), floor_i32(q.z))
}

/// Packs a cell into a key (coordinates wrap beyond ±2²⁰, which only merges cells
/// kilometres apart).
#[inline]
pub fn pack(c: IVec3) -> u64 {
    let f = |x: i32| (x.wrapping_add(OFFSET) as u64) & MASK;
    f(c.x) | (f(c.y) << BITS) | (f(c.z) << (2 * BITS))
}

/// Linear-probing map `u64 → u32`, sized once per use with [`reset`](VoxelMap::reset).
#[derive(Clone, Debug, Default)]
pub struct VoxelMap {
    keys: Vec<u64>,
    values: Vec<u32>,
    mask: usize,
    len: usize,
    limit: usize,
}

impl VoxelMap {
    /// Empties the map and makes room for at least `capacity` keys (the table is kept at
    /// most half full, so probes stay short).
    pub fn reset(&mut self, capacity: usize) {
        let slots = (capacity.max(8) * 2).next_power_of_two();
        if self.keys.len() != slots {
            self.keys.clear();
            self.keys.resize(slots, EMPTY);
            self.values.resize(slots, 0);
        } else {
            self.keys.fill(EMPTY);
        }
        self.mask = slots - 1;
        self.len = 0;
        self.limit = capacity.max(8);
    }

    /// Number of keys stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no key is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    #[inline]
    fn slot(&self, key: u64) -> usize {
        // Fibonacci hashing: the high bits of the product mix all input bits.
        (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32) as usize & self.mask
    }

    /// The value of `key`, inserting `next` (the current length) when absent.
    /// Returns `(value, inserted)`, or `None` when the map already holds `capacity` keys.
    #[inline]
    pub fn get_or_insert(&mut self, key: u64) -> Option<(u32, bool)> {
        let mut s = self.slot(key);
        loop {
            let k = self.keys[s];
            if k == key {
                return Some((self.values[s], false));
            }
            if k == EMPTY {
                if self.len >= self.limit {
                    return None;
                }
                self.keys[s] = key;
                let v = self.len as u32;
                self.values[s] = v;
                self.len += 1;
                return Some((v, true));
            }
            s = (s + 1) & self.mask;
        }
    }

    /// The value of `key`, if present.
    #[inline]
    pub fn get(&self, key: u64) -> Option<u32> {
        if self.keys.is_empty() {
            return None;
        }
        let mut s = self.slot(key);
        loop {
            let k = self.keys[s];
            if k == key {
                return Some(self.values[s]);
            }
            if k == EMPTY {
                return None;
            }
            s = (s + 1) & self.mask;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inserts_and_finds_distinct_cells() {
        let mut m = VoxelMap::default();
        m.reset(1000);
        for x in -10..10 {
            for y in -5..5 {
                let (v, new) = m.get_or_insert(pack(IVec3::new(x, y, 3))).unwrap();
                assert!(new);
                assert_eq!(v as usize, m.len() - 1);
            }
        }
        assert_eq!(m.len(), 200);
        assert_eq!(m.get(pack(IVec3::new(-10, -5, 3))), Some(0));
        assert_eq!(m.get(pack(IVec3::new(0, 0, 4))), None);
        assert_eq!(
            m.get_or_insert(pack(IVec3::new(-10, -5, 3))),
            Some((0, false))
        );
        m.reset(1000);
        assert!(m.is_empty());
        assert_eq!(m.get(pack(IVec3::new(-10, -5, 3))), None);
    }

    #[test]
    fn refuses_keys_beyond_capacity() {
        let mut m = VoxelMap::default();
        m.reset(10);
        for i in 0..10 {
            assert!(m.get_or_insert(pack(IVec3::new(i, 0, 0))).is_some());
        }
        assert!(m.get_or_insert(pack(IVec3::new(99, 0, 0))).is_none());
        // An existing key is still found when full.
        assert_eq!(m.get_or_insert(pack(IVec3::new(3, 0, 0))), Some((3, false)));
        assert_eq!(
            cell_of(Vec3::new(-0.01, 0.0, 0.25), 10.0),
            IVec3::new(-1, 0, 2)
        );
    }
}
