//! How many cores the work started on this thread may spread over. A run alone has the whole
//! machine, or `COURSE_CHECK_CORES` of it (for a CI that runs several course-checks or tests
//! at once); the chapter check's concurrent runs share it, so `verify` gives each of its job
//! threads its share. Only the schedule depends on the budget, never a result: recording,
//! training and evaluation give the same bits for any budget (a test holds them to it).

use std::cell::Cell;

thread_local! {
    /// 0: not set on this thread, so the machine's core count.
    static BUDGET: Cell<usize> = const { Cell::new(0) };
}

/// The variable that caps a process's cores.
pub const VAR: &str = "COURSE_CHECK_CORES";

/// This thread's budget: what [`with`] set, else the process's.
pub fn cores() -> usize {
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
}
