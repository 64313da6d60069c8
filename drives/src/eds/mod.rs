//! Electronic data sheets and device configuration files (CiA 306): reading EDS/DCF files into
//! the [`ObjectDictionary`](crate::od::ObjectDictionary) model, writing an EDS for a dictionary,
//! and a summary of the PDOs a file describes.

mod error;
mod ini;
mod reader;
mod summary;
mod value;
mod writer;

pub use error::{EdsError, EdsErrorKind};
pub use reader::{read_eds, Eds};
pub use summary::{pdo_summary, PdoDirection, PdoSummary};
pub use writer::write_eds;
