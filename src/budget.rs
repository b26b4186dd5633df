//! How many cores the work started on this thread may spread over. A run alone has the whole
//! machine, or `COURSE_CHECK_CORES` of it (for a CI that runs several course-checks or tests
//! at once); the chapter check's concurrent runs share it, so `verify` gives each of its job
//! threads its share. Only the schedule depends on the budget, never a result: recording,
//! training and evaluation give the same bits for any budget (a test holds them to it).

use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

thread_local! {
    /// 0: not set on this thread, so the machine's core count.
    static BUDGET: Cell<usize> = const { Cell::new(0) };
    /// A pool this thread works in: its cores are shared by its busy workers.
    static POOL: std::cell::RefCell<Option<Arc<Pool>>> = const { std::cell::RefCell::new(None) };
}

/// Workers sharing a budget of cores. Each asks at the start of each stage (and training
/// every few steps), so when a worker runs out of tasks the ones still busy take its cores.
pub struct Pool {
    cores: usize,
    busy: AtomicUsize,
}

impl Pool {
    /// A pool over this thread's budget, with `workers` of them busy to begin with.
    pub fn new(workers: usize) -> Arc<Pool> {
        Arc::new(Pool { cores: cores(), busy: AtomicUsize::new(workers.max(1)) })
    }

    /// Runs `f` as one of the pool's workers, on this thread; the worker counts as busy until
    /// `f` returns.
    pub fn work<T>(self: &Arc<Pool>, f: impl FnOnce() -> T) -> T {
        struct Leave(Arc<Pool>);
        impl Drop for Leave {
            fn drop(&mut self) {
                self.0.busy.fetch_sub(1, Ordering::AcqRel);
                POOL.with(|p| *p.borrow_mut() = None);
            }
        }
        POOL.with(|p| *p.borrow_mut() = Some(self.clone()));
        let _leave = Leave(self.clone());
        f()
    }

    fn share(&self) -> usize {
        (self.cores / self.busy.load(Ordering::Acquire).max(1)).max(1)
    }
}

/// The variable that caps a process's cores.
pub const VAR: &str = "COURSE_CHECK_CORES";
/// The most `COURSE_CHECK_CORES` may give.
const MAX_CORES: usize = 1024;

/// This thread's budget: its pool's share, else what [`with`] set, else the process's.
pub fn cores() -> usize {
    if let Some(share) = POOL.with(|p| p.borrow().as_ref().map(|p| p.share())) {
        return share;
    }
    match BUDGET.get() {
        0 => process().unwrap_or(None).unwrap_or_else(crate::wallclock::cores),
        n => n,
    }
}

/// `COURSE_CHECK_CORES` if set: a whole number of at least 1, else an error naming it.
pub fn process() -> anyhow::Result<Option<usize>> {
    match std::env::var(VAR) {
        Err(std::env::VarError::NotPresent) => Ok(None),
        Ok(s) => match s.trim().parse::<usize>() {
            // Each core is a thread spawned up front: a hundred thousand failed to spawn.
            Ok(n) if n > MAX_CORES => anyhow::bail!(
                "{VAR}={n} is more cores than this checker spreads over (at most {MAX_CORES}); give fewer, or unset it"
            ),
            Ok(n) if n >= 1 => Ok(Some(n)),
            _ => anyhow::bail!(
                "{VAR}={s:?} is not a core count; give a whole number of at least 1, or unset it"
            ),
        },
        Err(_) => anyhow::bail!("{VAR} is not valid UTF-8; give a whole number of at least 1, or unset it"),
    }
}

/// Runs `f` with a budget of `n` cores (at least 1) on this thread.
pub fn with<T>(n: usize, f: impl FnOnce() -> T) -> T {
    struct Restore(usize);
    impl Drop for Restore {
        fn drop(&mut self) {
            BUDGET.set(self.0);
        }
    }
    let _restore = Restore(BUDGET.replace(n.max(1)));
    f()
}

/// Runs `f` over `items` on `threads` threads, each taking the next item when it finishes one
/// (so a core a neighbour slows takes fewer, instead of holding up the rest), and returns the
/// results in item order. The calling thread first runs `first`, work only it can do (a tch
/// policy cannot be shared), then joins in. Cores this thread's pool frees meanwhile (a
/// neighbour finished, or waiting on another's work: [`idle`]) each start one more helper for
/// what is left. A panic on a helper is passed on to the caller.
pub fn share_out<T: Sync, R: Send, F>(
    items: &[T],
    threads: usize,
    first: impl FnOnce() -> F,
    f: impl Fn(&T) -> R + Sync,
) -> (F, Vec<R>) {
    let next = AtomicUsize::new(0);
    let at_start = cores();
    // Only a pool frees cores; outside one the budget is fixed, and not asked again per item.
    let in_pool = POOL.with(|p| p.borrow().is_some());
    std::thread::scope(|scope| {
        let helper = || scope.spawn(|| tagged(&next, items, &f, || {}));
        let mut helpers: Vec<_> = (1..threads.max(1)).map(|_| helper()).collect();
        let mine = first();
        let top_up = || {
            let freed = if in_pool { cores().saturating_sub(at_start) } else { 0 };
            while helpers.len() + 1 < threads.max(1) + freed && next.load(Ordering::Relaxed) + 1 < items.len()
            {
                helpers.push(helper());
            }
        };
        let mut all = tagged(&next, items, &f, top_up);
        for h in helpers {
            all.extend(h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)));
        }
        all.sort_by_key(|(i, _)| *i);
        (mine, all.into_iter().map(|(_, r)| r).collect())
    })
}

/// Runs `f`, a wait on another worker's work, with this thread's core left to the rest of its
/// pool meanwhile (none to leave outside a pool).
pub fn idle<T>(f: impl FnOnce() -> T) -> T {
    struct Back(Option<Arc<Pool>>);
    impl Drop for Back {
        fn drop(&mut self) {
            if let Some(pool) = &self.0 {
                pool.busy.fetch_add(1, Ordering::AcqRel);
            }
        }
    }
    let pool = POOL.with(|p| p.borrow().clone());
    if let Some(pool) = &pool {
        pool.busy.fetch_sub(1, Ordering::AcqRel);
    }
    let _back = Back(pool);
    f()
}

/// Takes items from `next` until none are left, calling `before_each` before each take:
/// (index, result) for each one taken.
fn tagged<T, R>(
    next: &AtomicUsize,
    items: &[T],
    f: &impl Fn(&T) -> R,
    mut before_each: impl FnMut(),
) -> Vec<(usize, R)> {
    let mut done = Vec::new();
    loop {
        before_each();
        let i = next.fetch_add(1, Ordering::Relaxed);
        let Some(item) = items.get(i) else { return done };
        done.push((i, f(item)));
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_budget_holds_inside_and_is_restored_after() {
        let machine = super::cores();
        assert_eq!(super::with(1, super::cores), 1);
        assert_eq!(super::with(0, super::cores), 1, "a budget is at least one core");
        assert_eq!(super::with(3, || super::with(2, super::cores)), 2);
        assert_eq!(super::cores(), machine);
    }

    /// Results come back in item order whoever took the item, after the caller's own work.
    #[test]
    fn shared_out_items_come_back_in_order() {
        let items: Vec<u64> = (0..50).collect();
        for threads in [1, 2, 5] {
            let slow = |x: &u64| {
                std::thread::sleep(std::time::Duration::from_micros(50 * (x % 3)));
                x * x
            };
            let (first, out) = super::share_out(&items, threads, || "mine", slow);
            assert_eq!(first, "mine");
            assert_eq!(out, items.iter().map(|x| x * x).collect::<Vec<_>>(), "{threads} threads");
        }
    }

    #[test]
    fn a_pool_shares_its_cores_among_the_busy_workers() {
        super::with(4, || {
            let pool = super::Pool::new(2);
            let (tx, rx) = std::sync::mpsc::channel();
            std::thread::scope(|s| {
                let p = pool.clone();
                s.spawn(move || p.work(|| tx.send(super::cores()).unwrap()));
                assert_eq!(rx.recv().unwrap(), 2, "two busy workers share four cores");
            });
            // The other worker has left: this one gets all four, and none once it leaves.
            assert_eq!(pool.work(super::cores), 4);
            assert_eq!(super::cores(), 4, "the pool's share outlived its worker");
        });
    }

    /// A worker waiting on another's work leaves its cores to the busy ones until it is back.
    #[test]
    fn an_idle_worker_leaves_its_cores_to_the_rest() {
        super::with(4, || {
            let pool = super::Pool::new(2);
            let (to_main, from_idle) = std::sync::mpsc::channel();
            let (to_idle, from_main) = std::sync::mpsc::channel::<()>();
            std::thread::scope(|s| {
                let p = pool.clone();
                s.spawn(move || {
                    p.work(|| {
                        super::idle(|| {
                            to_main.send(()).unwrap();
                            from_main.recv().unwrap();
                        });
                        to_main.send(()).unwrap();
                        from_main.recv().unwrap();
                    })
                });
                pool.work(|| {
                    from_idle.recv().unwrap();
                    assert_eq!(super::cores(), 4, "the waiting worker's cores are this one's");
                    to_idle.send(()).unwrap();
                    from_idle.recv().unwrap();
                    assert_eq!(super::cores(), 2, "back from its wait, it has its share again");
                    to_idle.send(()).unwrap();
                });
            });
            assert_eq!(super::idle(super::cores), 4, "outside a pool there is nothing to leave");
        });
    }

    /// Items shared out on one thread spread to a core the pool frees while they run.
    #[test]
    fn shared_out_items_spread_to_a_freed_core() {
        super::with(2, || {
            let pool = super::Pool::new(2);
            let (left, has_left) = std::sync::mpsc::channel::<()>();
            let (started, has_started) = std::sync::mpsc::channel::<()>();
            let items: Vec<u64> = (0..40).collect();
            let threads = std::thread::scope(|s| {
                let p = pool.clone();
                s.spawn(move || {
                    p.work(|| has_started.recv().unwrap());
                    left.send(()).unwrap();
                });
                pool.work(|| {
                    let on_thread = |x: &u64| {
                        std::thread::sleep(std::time::Duration::from_millis(1));
                        (*x, std::thread::current().id())
                    };
                    let first = || {
                        assert_eq!(super::cores(), 1, "two busy workers share two cores");
                        started.send(()).unwrap();
                        has_left.recv().unwrap();
                    };
                    let ((), out) = super::share_out(&items, super::cores(), first, on_thread);
                    assert_eq!(out.iter().map(|(x, _)| *x).collect::<Vec<_>>(), items);
                    out.iter().map(|(_, t)| *t).collect::<std::collections::HashSet<_>>().len()
                })
            });
            assert!(threads >= 2, "the freed core took some of the items ({threads} thread)");
        });
    }
}
