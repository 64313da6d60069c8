//! Errors of the EDS/DCF reader: each names the line, the section and the key.

use thiserror::Error;

/// What is wrong.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EdsErrorKind {
    /// A line that is neither a section header, a `key=value` pair nor a comment.
    #[error("expected `[section]` or `key=value`, found {0:?}")]
    Syntax(String),
    /// A `key=value` before the first section.
    #[error("entry outside any section")]
    OutsideSection,
    /// The same section twice.
    #[error("duplicate section (first at line {0})")]
    DuplicateSection(usize),
    /// A required key is missing.
    #[error("missing required key")]
    MissingKey,
    /// A number that does not parse.
    #[error("invalid number {0:?}")]
    Number(String),
    /// A data type index that is not a CiA 301 basic type.
    #[error("unknown data type {0:#06x}")]
    DataType(u32),
    /// An object code that is not in CiA 301 Table 42.
    #[error("unknown object type {0:#04x}")]
    ObjectType(u32),
    /// An access type that is not ro, wo, rw, rwr, rww or const.
    #[error("unknown access type {0:?}")]
    AccessType(String),
    /// A value that does not fit the object's data type.
    #[error("value {value:?} does not fit {data_type}")]
    Value {
        /// The text.
        value: String,
        /// The type's name.
        data_type: &'static str,
    },
    /// A sub-object section without its object section.
    #[error("sub-object of an object that has no section")]
    OrphanSub,
}

/// An error at a line of an EDS/DCF file.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("line {line}: [{section}]{}: {kind}", key.as_ref().map(|k| format!(" {k}")).unwrap_or_default())]
pub struct EdsError {
    /// 1-based line number.
    pub line: usize,
    /// The section (empty before the first).
    pub section: String,
    /// The key, when the error is about one.
    pub key: Option<String>,
    /// What is wrong.
    pub kind: EdsErrorKind,
}
