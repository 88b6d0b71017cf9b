//! The crate's one ring buffer: fixed capacity, storage written once at construction (the
//! time aligner's stream buffers, the stop detector's window, the live navigators' delay
//! line).

/// A ring buffer of fixed capacity whose storage is allocated and written once.
///
/// The storage, a power of two of slots at least the capacity asked for, is filled with a
/// given item in [`Ring::new`] and never reallocated; items are indexed by free-running
/// (wrapping) counters masked into it. So no slot needs an `Option` (no tag to write and
/// test per item), a push writes its slot without a first-pass branch, and a masked
/// counter is always a slot (no bounds check the optimiser cannot drop). At most
/// `capacity` items are held: the capacity, [`Ring::is_full`] and what a push into a full
/// ring drops are those of the capacity asked for, whatever the storage.
#[derive(Clone, Debug)]
pub struct Ring<T: Copy> {
    /// Invariant: `buf.len() == mask + 1` (sized once in [`Ring::new`]), so `i & mask` is
    /// in `buf` for every `i`.
    buf: Box<[T]>,
    /// The storage size (a power of two, at least `cap`) minus 1.
    mask: usize,
    cap: usize,
    /// Items removed so far (wrapping): the oldest held item is in slot `head & mask`.
    head: usize,
    /// Items pushed so far (wrapping): `tail - head` items, at most `cap`, are held, the
    /// `i`-th oldest in slot `(head + i) & mask`.
    tail: usize,
}

impl<T: Copy> Ring<T> {
    /// A ring holding at most `capacity` items (at least 2), its storage written with
    /// `fill` (what [`Ring::push_slot`] hands out before the slot held an item).
    pub fn new(capacity: usize, fill: T) -> Self {
        let cap = capacity.max(2);
        let size = cap.next_power_of_two();
        Self {
            buf: vec![fill; size].into_boxed_slice(),
            mask: size - 1,
            cap,
            head: 0,
            tail: 0,
        }
    }

    /// Slot `i & mask`.
    #[inline]
    fn at(&self, i: usize) -> &T {
        &self.buf[i & self.mask]
    }

    /// [`Ring::at`], mutably.
    #[inline]
    fn at_mut(&mut self, i: usize) -> &mut T {
        &mut self.buf[i & self.mask]
    }

    /// Number of items held.
    #[inline]
    pub fn len(&self) -> usize {
        self.tail.wrapping_sub(self.head)
    }

    /// Whether the ring is empty.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.tail == self.head
    }

    /// Whether the ring is full.
    #[inline]
    pub fn is_full(&self) -> bool {
        self.len() == self.cap
    }

    /// Append; when full, the oldest item is dropped and returned.
    #[inline(always)]
    pub fn push(&mut self, v: T) -> Option<T> {
        let dropped = if self.is_full() {
            let old = *self.at(self.head);
            self.head = self.head.wrapping_add(1);
            Some(old)
        } else {
            None
        };
        *self.at_mut(self.tail) = v;
        self.tail = self.tail.wrapping_add(1);
        dropped
    }

    /// Append an item written in place: returns its slot, which holds a stale item (or,
    /// before the slot held one, the ring's fill) to be overwritten. When full, the oldest
    /// item is dropped. For large items, which [`Ring::push`] would copy in.
    #[inline]
    pub fn push_slot(&mut self) -> &mut T {
        if self.is_full() {
            self.head = self.head.wrapping_add(1);
        }
        let i = self.tail;
        self.tail = i.wrapping_add(1);
        self.at_mut(i)
    }

    /// Remove and return the oldest item.
    #[inline]
    pub fn pop(&mut self) -> Option<T> {
        self.pop_ref().copied()
    }

    /// Remove the oldest item and return it by reference (no copy out: for large items).
    /// The reference is to its slot, which stays untouched until the next push.
    #[inline]
    pub fn pop_ref(&mut self) -> Option<&T> {
        if self.is_empty() {
            return None;
        }
        let i = self.head;
        self.head = i.wrapping_add(1);
        Some(self.at(i))
    }

    /// Drop the oldest item (nothing when empty).
    #[inline]
    pub fn discard(&mut self) {
        if !self.is_empty() {
            self.head = self.head.wrapping_add(1);
        }
    }

    /// Drop the oldest items while the one after it satisfies `drop_before` (the oldest
    /// item is then the last one that does, or the oldest of all); return the oldest item
    /// and, if held, the one after it (which does not). `None` when empty. With items in
    /// time order and `drop_before` "at or before `t`", the two bracket `t`.
    #[inline]
    pub fn seek(&mut self, drop_before: impl Fn(&T) -> bool) -> Option<(&T, Option<&T>)> {
        let tail = self.tail;
        let mut head = self.head;
        if head == tail {
            return None;
        }
        while tail.wrapping_sub(head) >= 2 {
            let next = head.wrapping_add(1);
            if !drop_before(self.at(next)) {
                break;
            }
            head = next;
        }
        self.head = head;
        let b = if tail.wrapping_sub(head) >= 2 {
            Some(self.at(head.wrapping_add(1)))
        } else {
            None
        };
        Some((self.at(head), b))
    }

    /// The `i`-th oldest item.
    #[inline]
    pub fn get(&self, i: usize) -> Option<T> {
        self.get_ref(i).copied()
    }

    /// The `i`-th oldest item, by reference.
    #[inline]
    pub fn get_ref(&self, i: usize) -> Option<&T> {
        if i >= self.len() {
            return None;
        }
        Some(self.at(self.head.wrapping_add(i)))
    }

    /// The `i`-th oldest item, mutably.
    #[inline]
    pub fn get_mut(&mut self, i: usize) -> Option<&mut T> {
        if i >= self.len() {
            return None;
        }
        let k = self.head.wrapping_add(i);
        Some(self.at_mut(k))
    }

    /// The oldest item, by reference (what [`Ring::pop`] would return, without copying it).
    #[inline]
    pub fn front(&self) -> Option<&T> {
        if self.is_empty() {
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
        if self.is_empty() {
            None
        } else {
            Some(self.at(self.tail.wrapping_sub(1)))
        }
    }

    /// Remove everything.
    pub fn clear(&mut self) {
        self.head = self.tail;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ring behaves like a bounded `VecDeque` through many wrap-arounds of its storage
    /// and of its counters (started just below `usize::MAX`), drops the oldest item when
    /// full (also when the capacity is the storage size, where the new item takes the
    /// dropped one's slot), whether the capacity is a power of two or not, also when it is
    /// cleared, and keeps its storage size (a power of two at least the capacity).
    #[test]
    fn ring_matches_a_bounded_deque() {
        for (cap, size, start) in [
            (5, 8, 0),
            (4, 4, 0),
            (2, 2, 0),
            (9, 16, 0),
            (5, 8, usize::MAX - 20),
            (4, 4, usize::MAX - 1),
            (3, 4, usize::MAX),
        ] {
            let mut r = Ring::new(cap, u64::MAX);
            (r.head, r.tail) = (start, start);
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
                        *r.push_slot() = k;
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
                assert_eq!(r.is_empty(), d.is_empty());
                assert_eq!(r.is_full(), d.len() == cap);
                assert_eq!(r.last(), d.back().copied());
                for i in 0..cap + 1 {
                    assert_eq!(r.get(i), d.get(i).copied());
                }
                assert_eq!(r.buf.len(), size);
            }
            r.clear();
            assert!(r.is_empty() && r.pop().is_none());
        }
    }

    /// A new ring's [`Ring::push_slot`] hands out the fill, a later one the item dropped
    /// or popped from that slot; [`Ring::get_mut`] writes the item [`Ring::get`] reads.
    #[test]
    fn push_slot_hands_out_the_fill_then_stale_items() {
        let mut r = Ring::new(2, 9u8);
        assert_eq!(*r.push_slot(), 9);
        *r.push_slot() = 1;
        assert_eq!(r.get(1), Some(1));
        // full: the oldest (the fill, never overwritten) is dropped, its slot handed out
        assert_eq!(*r.push_slot(), 9);
        *r.get_mut(0).expect("held") = 5;
        assert_eq!(r.pop(), Some(5));
        assert_eq!(r.get_mut(1), None);
    }

    /// `seek` keeps the oldest item at or before `t` (or the oldest of all) and the one
    /// after it, as a scan of a deque would.
    #[test]
    fn seek_matches_a_scan() {
        let mut r = Ring::new(6, (0u64, 0u64));
        (r.head, r.tail) = (usize::MAX - 100, usize::MAX - 100);
        let mut d = std::collections::VecDeque::new();
        let mut x = 3u64;
        let mut now = 0;
        for k in 0..3000u64 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            if !(x >> 33).is_multiple_of(4) {
                now += 1 + (x >> 60);
                r.push((now, k));
                if d.len() == 6 {
                    d.pop_front();
                }
                d.push_back((now, k));
            } else {
                let t = now.saturating_sub((x >> 58) * 2);
                while d.len() >= 2 && d[1].0 <= t {
                    d.pop_front();
                }
                let got = r.seek(|s| s.0 <= t).map(|(a, b)| (*a, b.copied()));
                assert_eq!(got, d.front().map(|a| (*a, d.get(1).copied())));
                assert_eq!(r.len(), d.len());
            }
        }
    }
}
