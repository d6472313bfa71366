//! How a pipeline tells its caller where it is: a stage begins (with a count of steps when it has one), steps
//! are done, the stage ends; warnings as they arise. The command line draws bars; a service records stages.

/// Receives a pipeline's progress. Every method has a default that ignores it.
pub trait Progress: Sync {
    /// A stage begins: `what` names it ("depth maps"), `total` counts its steps when they can be counted.
    fn begin(&self, what: &str, total: Option<u64>) {
        let _ = (what, total);
    }
    /// `done` steps of the current stage are finished.
    fn advance(&self, done: u64) {
        let _ = done;
    }
    /// The current stage is over.
    fn end(&self) {}
    /// Something a person should know, as soon as it is found.
    fn warn(&self, message: &str) {
        let _ = message;
    }
}

/// Progress that goes nowhere.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {}
