//! Progress of long stages: the library reports through [`Progress`]; the binary passes
//! [`Terminal`] (an indicatif bar on stderr, hidden when stderr is not a terminal), tests and
//! library users [`Quiet`] or their own.

/// Receives the progress of a long stage: `start` names it and its number of steps, `step`
/// moves it, `finish` ends it. Calls from one thread at a time.
pub trait Progress {
    /// A stage named `stage` begins, with `total` steps.
    fn start(&self, stage: &str, total: u64);
    /// `done` steps of the stage are done.
    fn step(&self, done: u64);
    /// The stage ended.
    fn finish(&self);
}

/// Reports nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Quiet;

impl Progress for Quiet {
    fn start(&self, _stage: &str, _total: u64) {}
    fn step(&self, _done: u64) {}
    fn finish(&self) {}
}

/// A progress bar on stderr; draws nothing when stderr is not a terminal (CI, pipes). Each
/// stage's end is also a debug note with its steps and seconds (`-v`), so a long build run
/// from a script still says where its time went.
#[derive(Debug, Default)]
pub struct Terminal {
    bar: std::sync::Mutex<Option<indicatif::ProgressBar>>,
}

/// The debug note of a stage's end: the bar keeps its name, steps and start.
fn note_end(bar: &indicatif::ProgressBar) {
    log::debug!(
        "{}: {} steps in {:.1} s",
        bar.message(),
        bar.length().unwrap_or(0),
        bar.elapsed().as_secs_f64()
    );
}

impl Terminal {
    /// A progress bar on standard error, drawn only when it is a terminal.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Progress for Terminal {
    fn start(&self, stage: &str, total: u64) {
        let bar = indicatif::ProgressBar::with_draw_target(
            Some(total),
            indicatif::ProgressDrawTarget::stderr(),
        );
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{msg:>22} [{bar:30}] {pos}/{len} {elapsed_precise} (eta {eta})",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_message(stage.to_string());
        if let Ok(mut b) = self.bar.lock() {
            if let Some(old) = b.take() {
                note_end(&old);
                old.finish_and_clear();
            }
            *b = Some(bar);
        }
    }

    fn step(&self, done: u64) {
        if let Ok(b) = self.bar.lock()
            && let Some(bar) = b.as_ref()
        {
            bar.set_position(done);
        }
    }

    fn finish(&self) {
        if let Ok(mut b) = self.bar.lock()
            && let Some(bar) = b.take()
        {
            note_end(&bar);
            bar.finish_and_clear();
        }
    }
}
