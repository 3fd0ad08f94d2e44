//! Cluster slots and member blocks (DESIGN "contiguous members"): slots come from a free
//! list; each cluster owns a block of `2^class` store slots, from per-class free lists or the
//! end of the store, and a decayed store is compacted. The arena behind §4.4's clusters.

use super::*;

impl Clusters {
    pub(super) fn alloc(&mut self) -> u32 {
        self.live += 1;
        if let Some(c) = self.free.pop() {
            self.alive[c as usize] = true;
            self.cull_due[c as usize] = f32::NEG_INFINITY;
            self.collide_due[c as usize] = f32::NEG_INFINITY;
            return c;
        }
        let c = self.alive.len() as u32;
        for a in 0..3 {
            self.centre[a].push(0.0);
            self.velocity[a].push(0.0);
            self.cell_lo[a].push(f32::NEG_INFINITY);
            self.cell_hi[a].push(f32::INFINITY);
        }
        self.bias.push([0.0; 6]);
        self.mass.push(0.0);
        self.start.push(NONE);
        self.count.push(0);
        self.class.push(0);
        self.alive.push(true);
        self.node.push(NONE);
        self.leaf_slot.push(NONE);
        self.roi.push(0);
        self.off_lo.push([0.0; 6]);
        self.off_hi.push([0.0; 6]);
        self.phi.push(self.shape, c as usize);
        self.age.push(0.0);
        self.min_death.push(f32::INFINITY);
        self.cull_due.push(f32::NEG_INFINITY);
        self.collide_due.push(f32::NEG_INFINITY);
        c
    }

    /// A block of `2^class` store slots: a freed one of that class, or new slots at the end.
    pub(super) fn block_alloc(&mut self, store: &mut ParticleStore, class: u8) -> u32 {
        let k = class as usize;
        if k >= self.free_blocks.len() {
            self.free_blocks.resize(k + 1, Vec::new());
        }
        match self.free_blocks[k].pop() {
            Some(s) => s,
            None => store.grow(1 << class) as u32,
        }
    }

    /// Asks for the rows of the slot the next [`Clusters::alloc`] will hand out (the top of the
    /// free list: freed long ago, so out of cache): forming a cluster writes one row of some
    /// twenty slot arrays and its Φ lane, each a cache miss one after another without this.
    /// A caller calls this, cuts its run of members, then forms.
    pub(crate) fn prefetch_next_slot(&self) {
        use crate::dynamics::prefetch;
        let Some(&c) = self.free.last() else {
            return;
        };
        let i = c as usize;
        self.prefetch_frame_rows(i);
        for a in 0..3 {
            prefetch(&self.cell_lo[a][i], 1);
            prefetch(&self.cell_hi[a][i], 1);
        }
        prefetch(&self.start[i], 1);
        prefetch(&self.class[i], 1);
        prefetch(&self.alive[i], 1);
        prefetch(&self.node[i], 1);
        prefetch(&self.leaf_slot[i], 1);
        prefetch(&self.roi[i], 1);
        prefetch(&self.cull_due[i], 1);
        prefetch(&self.collide_due[i], 1);
    }

    /// Asks for the block that the next cluster of `n` members will get (the top of its
    /// class's free list, freed long enough ago to be out of cache), every column, so that
    /// the writes of [`Clusters::form`] do not wait on it: a caller calls this, builds the
    /// members' states, then forms.
    pub(crate) fn prefetch_block_for(&self, store: &ParticleStore, n: usize) {
        let Some(&s) = self
            .free_blocks
            .get(class_for(n) as usize)
            .and_then(|f| f.last())
        else {
            return;
        };
        store.prefetch_block(s as usize, n);
    }

    /// Gives `c` a block, or a larger one, that holds `n` members (members move, in order).
    pub(super) fn reserve(&mut self, store: &mut ParticleStore, c: u32, n: usize) {
        let i = c as usize;
        if self.start[i] != NONE && n <= 1 << self.class[i] {
            return;
        }
        let class = class_for(n);
        let start = self.block_alloc(store, class);
        if self.start[i] != NONE {
            store.copy_range(
                self.start[i] as usize,
                start as usize,
                self.count[i] as usize,
            );
            self.free_blocks[self.class[i] as usize].push(self.start[i]);
        }
        self.start[i] = start;
        self.class[i] = class;
    }

    /// Frees an empty cluster's slot and its block.
    pub(crate) fn release(&mut self, c: u32) {
        let i = c as usize;
        debug_assert_eq!(self.count[i], 0);
        debug_assert!(self.alive[i]);
        if self.start[i] != NONE {
            self.free_blocks[self.class[i] as usize].push(self.start[i]);
            self.start[i] = NONE;
        }
        self.alive[i] = false;
        for a in 0..3 {
            self.centre[a][i] = 0.0;
            self.velocity[a][i] = 0.0;
            self.cell_lo[a][i] = f32::NEG_INFINITY;
            self.cell_hi[a][i] = f32::INFINITY;
        }
        self.bias[i] = [0.0; 6];
        self.mass[i] = 0.0;
        self.cull_due[i] = f32::INFINITY;
        self.collide_due[i] = f32::INFINITY;
        self.node[i] = NONE;
        self.live -= 1;
        self.free.push(c);
    }

    /// Compacts the store when the layout has decayed: once the store holds more than twice
    /// as many slots as live particles (and at least 4096), every live cluster's members are
    /// copied, in cluster order, into a fresh store with blocks just large enough. Amortised
    /// O(1) a particle: it runs only after the store has doubled past the live count.
    pub(crate) fn compact(&mut self, store: &mut ParticleStore) -> bool {
        if store.slots() <= 4096 || store.slots() <= 2 * store.len() {
            return false;
        }
        let mut fresh = ParticleStore::new();
        let next_id = store.next_raw();
        for c in 0..self.slots() {
            if !self.alive[c] {
                continue;
            }
            let n = self.count[c] as usize;
            let class = class_for(n);
            let start = fresh.grow(1 << class);
            let src = self.start[c] as usize;
            for a in 0..3 {
                fresh.pos[a][start..start + n].copy_from_slice(&store.pos[a][src..src + n]);
                fresh.vel[a][start..start + n].copy_from_slice(&store.vel[a][src..src + n]);
            }
            fresh.mass[start..start + n].copy_from_slice(&store.mass[src..src + n]);
            fresh.death[start..start + n].copy_from_slice(&store.death[src..src + n]);
            fresh.id[start..start + n].copy_from_slice(&store.id[src..src + n]);
            self.start[c] = start as u32;
            self.class[c] = class;
        }
        fresh.add_live(store.len());
        fresh.take_ids(next_id as usize);
        *store = fresh;
        for list in &mut self.free_blocks {
            list.clear();
        }
        true
    }
}
