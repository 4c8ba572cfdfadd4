//! Library errors. Every error a user can cause names the file or frame and what was expected.

use std::path::PathBuf;

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of the brushflow library.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An I/O error on a named path.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Input data that does not parse: a y4m header, a `.flo` file, an image, a JSON file, a
    /// data set's layout.
    #[error("{what}: {problem}")]
    Format {
        /// The file or stream, as the user names it (a path, `stdin`, `frame 4 of a.y4m`).
        what: String,
        /// What is wrong and what was expected.
        problem: String,
    },
    /// Two things that must agree do not: frame sizes, channel counts, tensor shapes.
    #[error("{what}: {problem}")]
    Mismatch {
        /// The operation or input that found the difference (`flow`, `backward warp`).
        what: String,
        /// The sizes found and what was expected.
        problem: String,
    },
    /// An option value or a combination of options that is not allowed.
    #[error("{option}: {problem}")]
    BadOption {
        /// The option, as the user names it (`--size`, `flow options`, `budget`).
        option: String,
        /// What is wrong and what was expected.
        problem: String,
    },
    /// A network file (the refinement model, a metric network, the motion prior) that is
    /// missing or does not have the expected interface.
    #[error("{path}: {problem}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What is wrong and what was expected (and how to make the file).
        problem: String,
    },
    /// A capture device that cannot be used (V4L2).
    #[error("{device}: {problem}")]
    Device {
        /// The device path.
        device: String,
        /// What is wrong and what was expected.
        problem: String,
    },
    /// A call the API does not allow in the current state (`push` after `finish`).
    #[error("{0}")]
    Usage(&'static str),
    /// A number that does not fit its type (a presentation time, a frame count).
    #[error("{0} overflow")]
    Overflow(&'static str),
    /// An external program brushflow runs (ffmpeg, ffprobe) that is not installed or that
    /// failed.
    #[error("{what}: {problem}")]
    Tool {
        /// The file the program was working on.
        what: String,
        /// Which program, what it was doing and what it reported (or how to install it).
        problem: String,
    },
    /// A panic caught in a stage or a method hook, turned into an error.
    #[error("{what} panicked: {message}")]
    Panicked {
        /// What panicked (`the method`, `the encode stage`).
        what: &'static str,
        /// The panic's message.
        message: String,
    },
    /// A state that cannot happen: a bug in brushflow (please report it with the message).
    #[error("internal: {0}")]
    Internal(&'static str),
    /// A name (of a method, a backend, a quality level...) that is not one of the known ones.
    #[error("unknown {what} `{name}` (expected {expected})")]
    UnknownName {
        /// What was named (`method`, `backend`, ...).
        what: &'static str,
        /// The name given.
        name: String,
        /// The known names, in words (`one of: a, b, c`, `a, b or c`).
        expected: String,
    },
    /// An option given to a method it does not apply to.
    #[error("{option} applies to the {applies_to} method only, not `{method}`")]
    NotApplicable {
        /// The option (`--model`, `--ablate`).
        option: &'static str,
        /// The method it applies to.
        applies_to: &'static str,
        /// The method it was given to.
        method: &'static str,
    },
    /// A number outside its range.
    #[error("{what} {value} is out of range (expected {min} to {max})")]
    OutOfRange {
        /// The setting, as the user names it.
        what: &'static str,
        /// The value given.
        value: String,
        /// Smallest allowed value.
        min: String,
        /// Largest allowed value.
        max: String,
    },
    /// A frame size that is empty or over a [`Limits`](crate::io::Limits) bound.
    #[error("{what}: frame size {width}x{height} {problem}")]
    FrameSize {
        /// Where the size was read (a file name or a stream description).
        what: String,
        /// Width read.
        width: usize,
        /// Height read.
        height: usize,
        /// What is wrong and what was expected.
        problem: String,
    },
    /// An image file that could not be decoded or encoded.
    #[error("{path}: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    /// An error inside one pipeline stage, with the frame it was working on.
    #[error("stage `{stage}`, {at}")]
    Stage {
        /// The stage name (`decode`, `analyse`, `flow`, `synth`, `post`, `encode`).
        stage: &'static str,
        /// Which frame, in words (e.g. "source frame 4", "output frame 9 (t = 0.5)").
        at: String,
        #[source]
        source: Box<Error>,
    },
    /// A GPU failure: no adapter, a lost device, an out-of-memory allocation, a kernel that
    /// does not build (the `composite` method then falls back to the CPU path).
    #[error("GPU: {0}")]
    Gpu(String),
    /// The memory a run needs is over what the operating system lets the process use
    /// (checked before the working set is allocated: on stable Rust a failed allocation
    /// aborts the process).
    #[error("{what}: {width}x{height} frames need about {need_mib} MiB of memory, but {limit}")]
    MemoryLimit {
        /// The input, as the user names it.
        what: String,
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
        /// The estimated working set, MiB.
        need_mib: u64,
        /// The limit, where it comes from and how much of it is in use, in words.
        limit: String,
    },
    /// The run was stopped by Ctrl-C / SIGTERM after the frames in flight were written.
    #[error("interrupted: stopped reading input after finishing the frames in flight; the output is complete with {written} frames")]
    Interrupted {
        /// Output frames written before stopping.
        written: u64,
    },
    /// The run was stopped by Ctrl-C / SIGTERM and its unfinished output removed (an
    /// all-or-nothing output: nothing appears under the output name).
    #[error("interrupted: stopped before the end of the input; the unfinished output ({written} frames) was removed and nothing was written")]
    Cancelled {
        /// Output frames that had been written to the temporary output.
        written: u64,
    },
}

impl Error {
    /// Shorthand for [`Error::Format`].
    pub fn format(what: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Format {
            what: what.into(),
            problem: problem.into(),
        }
    }

    /// Shorthand for [`Error::Mismatch`].
    pub fn mismatch(what: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Mismatch {
            what: what.into(),
            problem: problem.into(),
        }
    }

    /// Shorthand for [`Error::BadOption`].
    pub fn bad_option(option: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::BadOption {
            option: option.into(),
            problem: problem.into(),
        }
    }

    /// Shorthand for [`Error::Model`].
    pub fn model(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        Error::Model {
            path: path.into(),
            problem: problem.into(),
        }
    }

    /// Shorthand for [`Error::Device`].
    pub fn device(device: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Device {
            device: device.into(),
            problem: problem.into(),
        }
    }

    /// Shorthand for [`Error::Tool`].
    pub fn tool(what: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Tool {
            what: what.into(),
            problem: problem.into(),
        }
    }

    /// Shorthand for [`Error::OutOfRange`].
    pub fn out_of_range(
        what: &'static str,
        value: impl ToString,
        min: impl ToString,
        max: impl ToString,
    ) -> Self {
        Error::OutOfRange {
            what,
            value: value.to_string(),
            min: min.to_string(),
            max: max.to_string(),
        }
    }

    /// Shorthand for [`Error::FrameSize`].
    pub fn frame_size(
        what: impl Into<String>,
        width: usize,
        height: usize,
        problem: impl Into<String>,
    ) -> Self {
        Error::FrameSize {
            what: what.into(),
            width,
            height,
            problem: problem.into(),
        }
    }

    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// True when this error (or the error it wraps) is a broken pipe on an output: the reader
    /// went away (`| head`, a closed player), which a command line treats as a normal end.
    pub fn is_broken_pipe(&self) -> bool {
        match self {
            Error::Io { source, .. } => source.kind() == std::io::ErrorKind::BrokenPipe,
            Error::Stage { source, .. } => source.is_broken_pipe(),
            _ => false,
        }
    }
}
