//! Rust errors → Python exceptions.
//!
//! The exception classes live in `cfpose/_errors.py` so that each can derive from both
//! `cfpose.Error` and the built-in a caller already catches (`ValueError`,
//! `FileNotFoundError`, `OSError`, `RuntimeError`). The message is the Rust error's own
//! display, which names the file and the field.

use cfpose_data::DataError;
use cfpose_geom::GeomError;
use cfpose_net::NetError;
use pyo3::prelude::*;

/// The module that defines the exception classes.
const ERRORS_MODULE: &str = "cfpose._errors";

/// Which Python exception class an error becomes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    /// `cfpose.InvalidError` (a `ValueError`): content, settings or inputs that cannot work.
    Invalid,
    /// `cfpose.MissingFileError` (a `FileNotFoundError`).
    MissingFile,
    /// `cfpose.FileError` (an `OSError`): the file system refused otherwise.
    File,
    /// `cfpose.TorchError` (a `RuntimeError`): libtorch failed.
    Torch,
    /// `cfpose.TrainingError` (a `RuntimeError`): a run that diverged or cannot start.
    Training,
}

impl Class {
    fn name(self) -> &'static str {
        match self {
            Self::Invalid => "InvalidError",
            Self::MissingFile => "MissingFileError",
            Self::File => "FileError",
            Self::Torch => "TorchError",
            Self::Training => "TrainingError",
        }
    }
}

/// An error of the Rust crates, or one raised in Python already.
#[derive(Debug)]
pub enum Error {
    Data(DataError),
    Net(NetError),
    Geom(GeomError),
    Py(PyErr),
}

impl From<DataError> for Error {
    fn from(e: DataError) -> Self {
        Self::Data(e)
    }
}

impl From<NetError> for Error {
    fn from(e: NetError) -> Self {
        Self::Net(e)
    }
}

impl From<GeomError> for Error {
    fn from(e: GeomError) -> Self {
        Self::Geom(e)
    }
}

impl From<PyErr> for Error {
    fn from(e: PyErr) -> Self {
        Self::Py(e)
    }
}

/// Result of the functions the module exports.
pub type Result<T, E = Error> = std::result::Result<T, E>;

fn io_class(e: &std::io::Error) -> Class {
    if e.kind() == std::io::ErrorKind::NotFound {
        Class::MissingFile
    } else {
        Class::File
    }
}

fn data_class(e: &DataError) -> Class {
    match e {
        DataError::Io { source, .. } => io_class(source),
        _ => Class::Invalid,
    }
}

fn net_class(e: &NetError) -> Class {
    match e {
        NetError::Data(d) => data_class(d),
        NetError::CheckpointIo { source, .. } | NetError::Log { source, .. } => io_class(source),
        NetError::Torch(_) => Class::Torch,
        NetError::Diverged { .. } | NetError::RunDir { .. } => Class::Training,
        _ => Class::Invalid,
    }
}

/// A new exception of `class` with `message`.
pub fn raise(class: Class, message: String) -> PyErr {
    Python::attach(|py| {
        match py
            .import(ERRORS_MODULE)
            .and_then(|m| m.getattr(class.name()))
            .and_then(|c| c.call1((message,)))
        {
            Ok(instance) => PyErr::from_value(instance),
            Err(e) => e,
        }
    })
}

/// `cfpose.InvalidError(message)`.
pub fn invalid(message: String) -> PyErr {
    raise(Class::Invalid, message)
}

impl From<Error> for PyErr {
    fn from(e: Error) -> Self {
        match e {
            Error::Data(d) => raise(data_class(&d), d.to_string()),
            Error::Net(n) => raise(net_class(&n), n.to_string()),
            Error::Geom(g) => raise(Class::Invalid, g.to_string()),
            Error::Py(p) => p,
        }
    }
}
