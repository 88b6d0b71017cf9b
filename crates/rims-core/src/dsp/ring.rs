//! A ring buffer of fixed capacity, allocated once (the delay lines of the stop detector
//! and the live navigators).

/// A ring buffer of fixed capacity, allocated once.
///
/// The storage is reserved in [`Ring::with_capacity`] (rounded up to a power of two, so
/// that indices wrap by one mask instead of a compare or an integer division) and filled
/// on the first pass, so no slot needs an `Option` (no tag to write and test per item) and
/// no push allocates. At most `capacity` items are held: the capacity, [`Ring::is_full`] and
/// what a push into a full ring drops are those of the capacity asked for, whatever the
/// storage.
#[derive(Clone, Debug)]
pub struct Ring<T: Copy> {
    /// Slots `0..buf.len()` have been written; `buf.capacity() > mask`. Items are appended
    /// at `(head + len) & mask`, one slot further each push, so the first pass reaches the
    /// slots in order.
    ///
    /// Invariant (what [`Ring::at`] relies on): `buf.len() == mask + 1` (every slot
    /// written), or `head + len <= buf.len()`. So every held item's slot,
    /// `(head + i) & mask` for `i < len`, is below `buf.len()`. It holds when empty
    /// (`head = len = 0`), and every method keeps it: a push (into a ring that is not full,
    /// or after dropping the oldest) writes slot `head + len <= buf.len()` (no wrap before
    /// the storage is full), appending when it is `buf.len()`, so `head + len` stays at
    /// most `buf.len()`; dropping the oldest moves `head` up by one and `len` down by one
    /// (no wrap while `head < buf.len() < mask + 1`); `clear` empties; `buf` never shrinks.
    buf: Vec<T>,
    /// The storage size (a power of two, at least `cap`) minus 1.
    mask: usize,
    cap: usize,
    head: usize,
    len: usize,
}

impl<T: Copy> Ring<T> {
    /// A ring holding at most `capacity` items (at least 2).
    pub fn with_capacity(capacity: usize) -> Self {
        let cap = capacity.max(2);
        let size = cap.next_power_of_two();
        Self {
            buf: Vec::with_capacity(size),
            mask: size - 1,
            cap,
            head: 0,
            len: 0,
        }
    }

    /// `i` wrapped into the storage.
    #[inline]
    fn wrap(&self, i: usize) -> usize {
        i & self.mask
    }

    #[inline]
    fn slot(&self, i: usize) -> usize {
        self.wrap(self.head + i)
    }

    /// The item in slot `i`, which must hold an item: `i` is `head`, with `len > 0`, or
    /// `slot(k)` for some `k < len` (those slots are below `buf.len()`: the invariant on
    /// `buf`).
    #[inline]
    fn at(&self, i: usize) -> &T {
        &self.buf[i]
    }

    /// [`Ring::at`], mutably.
    #[inline]
    fn at_mut(&mut self, i: usize) -> &mut T {
        &mut self.buf[i]
    }

    /// Number of items held.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the ring is empty.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Whether the ring is full.
    #[inline]
    pub fn is_full(&self) -> bool {
        self.len == self.cap
    }

    /// Append; when full, the oldest item is dropped and returned.
    #[inline]
    pub fn push(&mut self, v: T) -> Option<T> {
        let dropped = if self.len == self.cap {
            // full, so not empty: `head` holds the oldest item
            let old = *self.at(self.head);
            self.head = self.slot(1);
            self.len -= 1;
            Some(old)
        } else {
            None
        };
        // slots are written in order 0, 1, …, size − 1, 0, …: the first pass appends into
        // the reserved storage (never reallocating), later passes overwrite
        let idx = self.slot(self.len);
        if idx < self.buf.len() {
            self.buf[idx] = v;
        } else {
            self.buf.push(v);
        }
        self.len += 1;
        dropped
    }

    /// Append an item written in place: returns its slot, which holds a stale item (on the
    /// first pass through the storage, `fill()`) to be overwritten. When full, the oldest item
    /// is dropped. For large items, which [`Ring::push`] would copy in.
    #[inline]
    pub fn push_slot(&mut self, fill: impl FnOnce() -> T) -> &mut T {
        if self.len == self.cap {
            self.head = self.slot(1);
            self.len -= 1;
        }
        let idx = self.slot(self.len);
        if idx >= self.buf.len() {
            // first pass: slots are reached in order, within the reserved storage
            self.buf.push(fill());
        }
        self.len += 1;
        // the newest item, `slot(len - 1)`
        self.at_mut(idx)
    }

    /// Remove and return the oldest item.
    #[inline]
    pub fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = *self.at(self.head);
        self.head = self.slot(1);
        self.len -= 1;
        Some(v)
    }

    /// Remove the oldest item and return it by reference (no copy out: for large items).
    /// The reference is to its slot, which stays untouched until the next push.
    #[inline]
    pub fn pop_ref(&mut self) -> Option<&T> {
        if self.len == 0 {
            return None;
        }
        let i = self.head;
        self.head = self.slot(1);
        self.len -= 1;
        // (held until this call: below `buf.len()`)
        Some(self.at(i))
    }

    /// Drop the oldest item (nothing when empty).
    #[inline]
    pub fn discard(&mut self) {
        if self.len > 0 {
            self.head = self.slot(1);
            self.len -= 1;
        }
    }

    /// The `i`-th oldest item.
    #[inline]
    pub fn get(&self, i: usize) -> Option<T> {
        self.get_ref(i).copied()
    }

    /// The `i`-th oldest item, by reference.
    #[inline]
    pub fn get_ref(&self, i: usize) -> Option<&T> {
        if i >= self.len {
            return None;
        }
        Some(self.at(self.slot(i)))
    }

    /// The `i`-th oldest item, mutably.
    #[inline]
    pub fn get_mut(&mut self, i: usize) -> Option<&mut T> {
        if i >= self.len {
            return None;
        }
        let k = self.slot(i);
        Some(self.at_mut(k))
    }

    /// The oldest item, by reference (what [`Ring::pop`] would return, without copying it).
    #[inline]
    pub fn front(&self) -> Option<&T> {
        if self.len == 0 {
            None
        } else {
            Some(self.at(self.head))
        }
    }

    /// The newest item.
    #[inline]
    pub fn last(&self) -> Option<T> {
        self.last_ref().copied()
    }

    /// The newest item, by reference.
    #[inline]
    pub fn last_ref(&self) -> Option<&T> {
        if self.len == 0 {
            None
        } else {
            Some(self.at(self.slot(self.len - 1)))
        }
    }

    /// Remove everything.
    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ring behaves like a bounded `VecDeque` through many wrap-arounds, drops the
    /// oldest item when full, and never grows its storage (a power of two at least the
    /// capacity), whether the capacity is a power of two or not, also when it is cleared on
    /// the first pass through its storage (the unchecked slot accesses assert their
    /// invariant in debug builds).
    #[test]
    fn ring_matches_a_bounded_deque() {
        for (cap, size) in [(5, 8), (4, 4), (2, 2), (9, 16)] {
            let mut r = Ring::with_capacity(cap);
            let mut d = std::collections::VecDeque::new();
            let mut x = 7u64 + cap as u64;
            for k in 0..3000u64 {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                if (x >> 20).is_multiple_of(97) {
                    r.clear();
                    d.clear();
                } else if !(x >> 33).is_multiple_of(3) {
                    let dropped = if (x >> 50).is_multiple_of(2) {
                        r.push(k)
                    } else {
                        let full = r.is_full();
                        let old = r.front().copied();
                        *r.push_slot(|| u64::MAX) = k;
                        if full {
                            old
                        } else {
                            None
                        }
                    };
                    if d.len() == cap {
                        assert_eq!(dropped, d.pop_front());
                    } else {
                        assert_eq!(dropped, None);
                    }
                    d.push_back(k);
                } else if (x >> 40).is_multiple_of(2) {
                    assert_eq!(r.front().copied(), d.front().copied());
                    if (x >> 45).is_multiple_of(2) {
                        assert_eq!(r.pop(), d.pop_front());
                    } else {
                        assert_eq!(r.pop_ref().copied(), d.pop_front());
                    }
                } else {
                    r.discard();
                    d.pop_front();
                }
                assert_eq!(r.len(), d.len());
                assert_eq!(r.is_full(), d.len() == cap);
                assert_eq!(r.last(), d.back().copied());
                for i in 0..cap + 1 {
                    assert_eq!(r.get(i), d.get(i).copied());
                }
                assert!(r.buf.capacity() == size && r.buf.len() <= size);
            }
            r.clear();
            assert!(r.is_empty() && r.pop().is_none());
        }
    }
}
