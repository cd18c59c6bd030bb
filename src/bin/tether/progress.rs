//! The progress line on stderr: the stage or the iteration with its chi2, and the time elapsed.
//! It appears once a run has taken a second, and only when stderr is a terminal; piped or
//! redirected output never sees it.

use std::io::IsTerminal;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How long a run goes before its progress line is drawn: a second, or
/// `TETHER_PROGRESS_DELAY_MS` milliseconds (the tests set 0).
fn delay() -> Duration {
    std::env::var("TETHER_PROGRESS_DELAY_MS")
        .ok()
        .and_then(|ms| ms.parse().ok())
        .map_or(Duration::from_secs(1), Duration::from_millis)
}

/// A progress line; a no-op unless stderr is a terminal.
pub(crate) struct Progress {
    bar: Option<ProgressBar>,
    /// Set when the run ends; the delayed start checks it under the lock, so a line is never
    /// shown after it was cleared.
    done: Arc<Mutex<bool>>,
}

impl Progress {
    /// A line that starts drawing after [`delay`] if stderr is a terminal.
    pub(crate) fn start() -> Self {
        let done = Arc::new(Mutex::new(false));
        if !std::io::stderr().is_terminal() {
            return Self { bar: None, done };
        }
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::hidden());
        bar.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
                .expect("a valid template"),
        );
        let (shown, finished) = (bar.clone(), done.clone());
        std::thread::spawn(move || {
            std::thread::sleep(delay());
            let finished = finished.lock().unwrap_or_else(|e| e.into_inner());
            if !*finished {
                shown.set_draw_target(ProgressDrawTarget::stderr());
                shown.enable_steady_tick(Duration::from_millis(200));
            }
        });
        Self {
            bar: Some(bar),
            done,
        }
    }

    /// What the run is doing now.
    pub(crate) fn set(&self, message: impl Into<String>) {
        if let Some(bar) = &self.bar {
            bar.set_message(message.into());
        }
    }

    /// Runs `print` with the line lifted, so that output to the same terminal does not mix
    /// with it.
    pub(crate) fn suspend<R>(&self, print: impl FnOnce() -> R) -> R {
        match &self.bar {
            Some(bar) => bar.suspend(print),
            None => print(),
        }
    }
}

impl Drop for Progress {
    /// Clears the line, so that what follows on stderr starts on a clean line.
    fn drop(&mut self) {
        let mut done = self.done.lock().unwrap_or_else(|e| e.into_inner());
        *done = true;
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
