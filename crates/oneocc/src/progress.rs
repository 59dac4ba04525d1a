//! A progress line on stderr for long runs (only when stderr is a terminal).

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Counts work done out of a total and redraws `label [=====>    ] done/total ETA` at most
/// ten times a second.
pub struct Progress {
    label: &'static str,
    total: usize,
    done: usize,
    start: Instant,
    last_draw: Option<Instant>,
    visible: bool,
}

impl Progress {
    /// A progress line for `total` items.
    pub fn new(label: &'static str, total: usize) -> Self {
        Self {
            label,
            total,
            done: 0,
            start: Instant::now(),
            last_draw: None,
            visible: std::io::stderr().is_terminal(),
        }
    }

    /// One more item done.
    pub fn tick(&mut self) {
        self.done += 1;
        let now = Instant::now();
        if self.visible
            && (self.done == self.total
                || self
                    .last_draw
                    .is_none_or(|t| now - t > Duration::from_millis(100)))
        {
            self.last_draw = Some(now);
            let width = 30;
            let filled = (width * self.done).checked_div(self.total).unwrap_or(width);
            let elapsed = self.start.elapsed().as_secs_f64();
            let eta = elapsed / self.done as f64 * (self.total - self.done) as f64;
            let bar: String = (0..width)
                .map(|i| {
                    if i < filled {
                        '='
                    } else if i == filled {
                        '>'
                    } else {
                        ' '
                    }
                })
                .collect();
            eprint!(
                "\r{} [{bar}] {}/{} ETA {eta:.0}s ",
                self.label, self.done, self.total
            );
            if self.done == self.total {
                eprintln!();
            }
            let _ = std::io::stderr().flush();
        }
    }
}
