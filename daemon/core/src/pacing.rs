//! The overrun rule every paced loop uses (the daemon, the benchmarks' baselines): absolute
//! deadlines one period apart; after an overrun, the next deadline still ahead, never a burst
//! of catch-up steps. Pure arithmetic on nanoseconds; the sleeping is done at the edge.

/// The deadline after `deadline` for a loop of `period` ns that finished its step at `now`: the
/// next one if it is still ahead, otherwise the first one still ahead. Returns it and whether
/// the step overran.
pub fn next_deadline(deadline: u64, period: u64, now: u64) -> (u64, bool) {
    let next = deadline + period;
    if now > next {
        (next + ((now - next) / period + 1) * period, true)
    } else {
        (next, false)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn overruns_resynchronise_to_the_next_deadline_ahead() {
        assert_eq!(super::next_deadline(1000, 100, 1050), (1100, false));
        assert_eq!(super::next_deadline(1000, 100, 1100), (1100, false));
        assert_eq!(super::next_deadline(1000, 100, 1101), (1200, true));
        assert_eq!(super::next_deadline(1000, 100, 1750), (1800, true));
    }
}
