//! `Progress`: a status line on standard error, redrawn in place on a terminal (carriage return
//! and erase-line, at most every 200 ms) and written as a plain line every 5 s when standard
//! error is a file or a pipe, so that a log of `nrb run … 2> log` is lines, not one line of
//! carriage returns and escape codes.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

#[derive(Debug)]
pub struct Progress {
    tty: bool,
    last: Option<Instant>,
    /// A line is drawn in place on the terminal and not yet ended.
    open: bool,
}

impl Default for Progress {
    fn default() -> Self {
        Self::new()
    }
}

impl Progress {
    pub fn new() -> Self {
        Self {
            tty: std::io::stderr().is_terminal(),
            // The first line waits one interval: work that ends sooner prints only its result.
            last: Some(Instant::now()),
            open: false,
        }
    }

    fn interval(&self) -> Duration {
        if self.tty {
            Duration::from_millis(200)
        } else {
            Duration::from_secs(5)
        }
    }

    /// Shows the line `line()` builds if the interval since the last one has passed, or always
    /// with `force` (a final state). `line` is called only when it is shown.
    pub fn update(&mut self, force: bool, line: impl FnOnce() -> String) {
        if !force && self.last.is_some_and(|t| t.elapsed() < self.interval()) {
            return;
        }
        self.last = Some(Instant::now());
        let mut err = std::io::stderr().lock();
        // A closed standard error is no reason to stop the work the line reports on.
        let _ = if self.tty {
            self.open = true;
            write!(err, "\r\x1b[2K{}", line())
        } else {
            writeln!(err, "{}", line())
        };
        let _ = err.flush();
    }

    /// Prints `text` on a line of its own, replacing a line drawn in place.
    pub fn message(&mut self, text: &str) {
        let mut err = std::io::stderr().lock();
        if self.open {
            let _ = write!(err, "\r\x1b[2K");
            self.open = false;
        }
        let _ = writeln!(err, "{text}");
    }

    /// Ends a line drawn in place, so that what follows starts on a line of its own.
    pub fn finish(&mut self) {
        if self.open {
            self.open = false;
            let _ = writeln!(std::io::stderr().lock());
        }
    }
}
