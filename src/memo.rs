//! What a check's runs share, so nothing is computed twice: evaluations and recordings, each a
//! pure function of its inputs, which a key names as one sha256. An evaluation's are who
//! drives, which placements, how many steps and the tolerance ([`crate::eval::key`]): the no-op
//! and the expert do the same thing on every seed, and a `--break obs_swap` run deploys the
//! clean run's very weights. A recording's are the scripted expert's seed, demos, steps and
//! model (`pipeline`): a `--loss raw` run records what the clean run of its seed recorded. The
//! first run to need a key makes it; the others take a copy. The runs a claim compares bit for
//! bit keep out (`verify`), so such a claim still compares two computations.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};

pub struct Memo<V> {
    slots: Mutex<HashMap<String, Slot<V>>>,
    changed: Condvar,
    made: AtomicUsize,
    reused: AtomicUsize,
}

impl<V> Default for Memo<V> {
    fn default() -> Self {
        Memo {
            slots: Mutex::default(),
            changed: Condvar::new(),
            made: AtomicUsize::new(0),
            reused: AtomicUsize::new(0),
        }
    }
}

enum Slot<V> {
    /// A run has claimed the key and is making it.
    Making,
    Made(V),
}

/// What [`Memo::lookup`] found for a key.
pub enum Lookup<'a, V> {
    /// Made already: a copy.
    Made(V),
    /// Nobody has it: the caller makes it and fills the claim.
    Mine(Claim<'a, V>),
    /// Another run is making it: [`Memo::wait`] for it once the caller's own claims are filled.
    Making,
}

/// The right and duty to make one value. Dropped unfilled (an error, a panic), it frees
/// the key, and whoever waits on it makes it instead.
pub struct Claim<'a, V> {
    memo: &'a Memo<V>,
    key: String,
    filled: bool,
}

impl<V: Clone> Memo<V> {
    pub fn lookup(&self, key: &str) -> Lookup<'_, V> {
        let mut slots = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        match slots.get(key) {
            Some(Slot::Made(e)) => {
                self.reused.fetch_add(1, Ordering::Relaxed);
                Lookup::Made(e.clone())
            }
            Some(Slot::Making) => Lookup::Making,
            None => {
                slots.insert(key.to_string(), Slot::Making);
                Lookup::Mine(Claim { memo: self, key: key.to_string(), filled: false })
            }
        }
    }

    /// Blocks until the run making `key` has filled it (a copy) or given it up (`None`: make
    /// it yourself). A run waits only after filling all its own claims, so two runs never
    /// wait on each other; meanwhile its core goes to the rest of its pool (`budget::idle`).
    pub fn wait(&self, key: &str) -> Option<V> {
        crate::budget::idle(|| {
            let mut slots = self.slots.lock().unwrap_or_else(|e| e.into_inner());
            loop {
                match slots.get(key) {
                    Some(Slot::Made(e)) => {
                        self.reused.fetch_add(1, Ordering::Relaxed);
                        return Some(e.clone());
                    }
                    Some(Slot::Making) => slots = self.changed.wait(slots).unwrap_or_else(|e| e.into_inner()),
                    None => return None,
                }
            }
        })
    }

    /// Values made, and values taken from the memo instead of made again.
    pub fn counts(&self) -> (usize, usize) {
        (self.made.load(Ordering::Relaxed), self.reused.load(Ordering::Relaxed))
    }
}

impl<V: Clone> std::fmt::Debug for Memo<V> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (made, reused) = self.counts();
        f.debug_struct("Memo").field("made", &made).field("reused", &reused).finish()
    }
}

impl<V> Claim<'_, V> {
    pub fn fill(mut self, value: &V)
    where
        V: Clone,
    {
        let mut slots = self.memo.slots.lock().unwrap_or_else(|e| e.into_inner());
        slots.insert(self.key.clone(), Slot::Made(value.clone()));
        self.memo.made.fetch_add(1, Ordering::Relaxed);
        self.filled = true;
        self.memo.changed.notify_all();
    }
}

impl<V> Drop for Claim<'_, V> {
    fn drop(&mut self) {
        if !self.filled {
            let mut slots = self.memo.slots.lock().unwrap_or_else(|e| e.into_inner());
            slots.remove(&self.key);
            self.memo.changed.notify_all();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Evaluation;

    fn evaluation(rate: f64) -> Evaluation {
        Evaluation { rate, episodes: Vec::new() }
    }

    #[test]
    fn the_first_to_ask_makes_it_and_the_rest_take_a_copy() {
        let memo = Memo::<Evaluation>::default();
        let Lookup::Mine(claim) = memo.lookup("k") else { panic!("a new key is the asker's to make") };
        assert!(matches!(memo.lookup("k"), Lookup::Making));
        claim.fill(&evaluation(0.25));
        let Lookup::Made(e) = memo.lookup("k") else { panic!("a filled key is made") };
        assert_eq!(e.rate, 0.25);
        assert!(matches!(memo.lookup("other"), Lookup::Mine(_)), "keys are told apart");
        assert_eq!(memo.counts(), (1, 1));
    }

    #[test]
    fn a_waiter_gets_what_another_thread_fills() {
        let memo = Memo::<Evaluation>::default();
        let Lookup::Mine(claim) = memo.lookup("k") else { panic!() };
        std::thread::scope(|s| {
            let waiter = s.spawn(|| memo.wait("k").map(|e| e.rate));
            std::thread::sleep(std::time::Duration::from_millis(20));
            claim.fill(&evaluation(0.5));
            assert_eq!(waiter.join().unwrap(), Some(0.5));
        });
    }

    #[test]
    fn a_claim_given_up_frees_the_key_for_the_waiter() {
        let memo = Memo::<Evaluation>::default();
        let Lookup::Mine(claim) = memo.lookup("k") else { panic!() };
        std::thread::scope(|s| {
            let waiter = s.spawn(|| memo.wait("k").is_none());
            std::thread::sleep(std::time::Duration::from_millis(20));
            drop(claim);
            assert!(waiter.join().unwrap(), "the waiter is told to make it itself");
        });
        assert!(matches!(memo.lookup("k"), Lookup::Mine(_)), "nothing half-made stays behind");
        assert_eq!(memo.counts(), (0, 0));
    }
}
