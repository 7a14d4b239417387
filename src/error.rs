//! The class of every error, which alone decides the exit code (`cli` turns it into one):
//! usage or configuration 2, I/O, unreadable input and internal failures 1. Data loss (3) is
//! not an error: a verb that finished but lost records returns it as its outcome.

use crate::dataset::manifest::ManifestError;
use crate::dataset::unit::UnitError;
use crate::ingest::IngestError;
use crate::pipeline::PipelineError;
use crate::replay::ReplayError;
use crate::report::ReportError;
use crate::sim::scenario::SimError;

/// What kind of failure an error is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorClass {
    /// The user's to mend: a bad flag, config or dataset (exit 2).
    Usage,
    /// Finished, but records were rejected or unreadable (exit 3).
    DataLoss,
    /// I/O, unreadable input, a broken invariant or a thread that panicked (exit 1).
    Failure,
}

impl ErrorClass {
    pub const fn exit_code(self) -> i32 {
        match self {
            ErrorClass::Usage => 2,
            ErrorClass::DataLoss => 3,
            ErrorClass::Failure => 1,
        }
    }
}

/// An error that knows its class.
pub trait Classify {
    fn class(&self) -> ErrorClass;
}

impl Classify for IngestError {
    fn class(&self) -> ErrorClass {
        match self {
            IngestError::Usage(_) => ErrorClass::Usage,
            _ => ErrorClass::Failure,
        }
    }
}

impl Classify for ReplayError {
    fn class(&self) -> ErrorClass {
        match self {
            ReplayError::Config(_) => ErrorClass::Usage,
            _ => ErrorClass::Failure,
        }
    }
}

impl Classify for SimError {
    fn class(&self) -> ErrorClass {
        match self {
            SimError::Scenario(_) => ErrorClass::Usage,
            _ => ErrorClass::Failure,
        }
    }
}

impl Classify for ReportError {
    fn class(&self) -> ErrorClass {
        match self {
            ReportError::Config(_) | ReportError::Mismatch(_) => ErrorClass::Usage,
            _ => ErrorClass::Failure,
        }
    }
}

impl Classify for UnitError {
    fn class(&self) -> ErrorClass {
        match self {
            UnitError::Locked { .. } | UnitError::Foreign { .. } => ErrorClass::Usage,
            UnitError::Io { .. } => ErrorClass::Failure,
        }
    }
}

impl Classify for ManifestError {
    fn class(&self) -> ErrorClass {
        match self {
            ManifestError::Io { .. } => ErrorClass::Failure,
            ManifestError::Missing { .. } | ManifestError::Key { .. } => ErrorClass::Usage,
        }
    }
}

impl Classify for PipelineError {
    fn class(&self) -> ErrorClass {
        match self {
            PipelineError::Config(_) | PipelineError::Exists(_) => ErrorClass::Usage,
            PipelineError::Sim(e) => e.class(),
            PipelineError::Ingest(e) => e.class(),
            PipelineError::Replay { source, .. } => source.class(),
            PipelineError::Report(e) => e.class(),
            PipelineError::Internal(_) | PipelineError::Io { .. } => ErrorClass::Failure,
        }
    }
}

/// The class of an error chain: that of the first error in it that has one (a context added
/// around an error keeps its class), else `Failure`.
pub fn class_of(e: &(dyn std::error::Error + 'static)) -> ErrorClass {
    let mut cur = Some(e);
    while let Some(e) = cur {
        macro_rules! try_class {
            ($($t:ty),*) => {$(
                if let Some(x) = e.downcast_ref::<$t>() {
                    return x.class();
                }
            )*};
        }
        try_class!(PipelineError, IngestError, ReplayError, SimError, ReportError, UnitError, ManifestError);
        cur = e.source();
    }
    ErrorClass::Failure
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_class_decides_the_exit_code_through_contexts_and_wrappers() {
        let replay = |e| PipelineError::Replay { mode: crate::replay::Mode::Joint, source: e };
        let cases: Vec<(Box<dyn std::error::Error + 'static>, i32)> = vec![
            (Box::new(ReplayError::Config("x".into())), 2),
            (Box::new(ReplayError::Internal("the mechanization thread panicked".into())), 1),
            (Box::new(replay(ReplayError::Config("x".into()))), 2),
            (Box::new(replay(ReplayError::Internal("x".into()))), 1),
            (Box::new(IngestError::Usage("x".into())), 2),
            (Box::new(IngestError::Internal("no sha256".into())), 1),
            (Box::new(PipelineError::Ingest(IngestError::Usage("x".into()))), 2),
            (Box::new(PipelineError::Sim(SimError::Internal("x".into()))), 1),
            (Box::new(PipelineError::Sim(SimError::Scenario("x".into()))), 2),
            (Box::new(ReportError::Mismatch("x".into())), 2),
            (Box::new(UnitError::Locked { dir: "d".into(), lock: "l".into() }), 2),
            (Box::new(ManifestError::Missing { path: "p".into() }), 2),
            (Box::new(std::io::Error::other("disk")), 1),
        ];
        for (e, code) in cases {
            assert_eq!(class_of(e.as_ref()).exit_code(), code, "{e}");
        }
    }
}
