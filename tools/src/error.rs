//! What went wrong in an evaluator: a library's or the OS's error (with what was being
//! done, where the caller says), one of the project's own errors, or a run or
//! measurement that did not do what it must (in words naming it).

use std::fmt::Display;

type Boxed = Box<dyn std::error::Error + Send + Sync>;

#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    /// An error with what was being done (the file, the command, the step).
    #[error("{context}: {source}")]
    Context { context: String, source: Boxed },
    #[error(transparent)]
    Report(#[from] cdhrm_report::ReportError),
    #[error(transparent)]
    Log(#[from] cdhrm_runlog::log::LogError),
    #[error(transparent)]
    Viewer(#[from] cdhrm_viewer::client::ClientError),
    #[error(transparent)]
    Config(#[from] cdhrm_shared::ConfigError),
    /// A library's or the OS's error as it says itself (shared memory, Zenoh, raw
    /// sockets, files where the message names them).
    #[error(transparent)]
    Library(#[from] Boxed),
    /// A run, helper or measurement that did not do what it must.
    #[error("{0}")]
    Failed(String),
}

/// The errors taken as they are, boxed.
macro_rules! library_errors {
    ($($t:ty),* $(,)?) => {
        $(impl From<$t> for ToolError {
            fn from(e: $t) -> Self {
                ToolError::Library(Box::new(e))
            }
        })*
    };
}

library_errors!(
    std::io::Error,
    serde_json::Error,
    toml::ser::Error,
    cdhrm_hal::ethercat::socket::OpenError,
    cdhrm_launcher::hal::WireError,
    cdhrm_launcher::supervision::ReadError,
    cdhrm_shared::hosts::LinkError,
    cdhrm_kinematics::ik::IkError,
    plotters::drawing::DrawingAreaErrorKind<std::io::Error>,
);

/// `.map_err(context("what was being done"))`.
pub fn context<E: Into<Boxed>>(context: impl Display) -> impl FnOnce(E) -> ToolError {
    move |source| ToolError::Context { context: context.to_string(), source: source.into() }
}

/// A failure in words.
pub fn failed(text: impl Into<String>) -> ToolError {
    ToolError::Failed(text.into())
}
