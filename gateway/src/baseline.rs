//! The file of the axes' friction baselines (condition monitoring, issue 19): next to the
//! configuration (`<config stem>.baseline.toml`, or `gateway.friction_baseline`), one table
//! per axis name, written by the gateway when an axis learns its baseline and read at the
//! next start, so that a restart does not forget what the machine was like at commissioning.
//!
//! ```toml
//! [axis.infeed]
//! sliding_nm = 0.35
//! viscous_nm_s_rad = 0.0
//! recorded_unix_s = 1766556000
//! ```
//!
//! An axis' table deleted (or the PLC's relearn command) makes it learn again. The tables of
//! axes no longer configured are kept when the file is written again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use control::condition::FrictionLevels;
use serde::{Deserialize, Serialize};

/// One axis' baseline as kept.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recorded {
    /// The sliding level [N m].
    pub sliding_nm: f64,
    /// The viscous slope [N m s/rad].
    pub viscous_nm_s_rad: f64,
    /// When it was learnt [Unix s].
    #[serde(default)]
    pub recorded_unix_s: u64,
}

impl Recorded {
    pub fn levels(&self) -> FrictionLevels {
        FrictionLevels {
            sliding_nm: self.sliding_nm,
            viscous_nm_s_rad: self.viscous_nm_s_rad,
        }
    }
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct BaselineFile {
    #[serde(default)]
    axis: BTreeMap<String, Recorded>,
}

/// `<dir>/<stem>.baseline.toml` for the configuration file `config`.
pub fn default_path(config: &Path) -> PathBuf {
    let stem = config
        .file_stem()
        .map_or_else(|| "linegate".into(), |s| s.to_string_lossy().into_owned());
    config
        .parent()
        .unwrap_or(Path::new(""))
        .join(format!("{stem}.baseline.toml"))
}

/// The baselines in `path` by axis name; a file that does not exist holds none. The error
/// names what is wrong (the toml crate's message carries the line), or the axis whose
/// baseline is not a usable number.
pub fn read(path: &Path) -> Result<BTreeMap<String, Recorded>, String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(e) => return Err(e.to_string()),
    };
    let file: BaselineFile = toml::from_str(&text).map_err(|e| e.to_string().trim().to_string())?;
    for (name, r) in &file.axis {
        if !(r.sliding_nm.is_finite() && r.sliding_nm.abs() > 1e-9) {
            return Err(format!(
                "axis.{name}.sliding_nm is {}, must be a finite non-zero torque",
                r.sliding_nm
            ));
        }
        if !r.viscous_nm_s_rad.is_finite() {
            return Err(format!(
                "axis.{name}.viscous_nm_s_rad is {}, must be finite",
                r.viscous_nm_s_rad
            ));
        }
    }
    Ok(file.axis)
}

/// Writes `baselines` to `path`, keeping the tables of other axes already there: written to
/// a temporary file beside it and renamed over it, so a crash leaves the old file or the new.
pub fn write(path: &Path, baselines: &BTreeMap<String, Recorded>) -> Result<(), String> {
    let mut all = read(path).unwrap_or_default();
    all.extend(baselines.iter().map(|(k, v)| (k.clone(), *v)));
    let body = toml::to_string(&BaselineFile { axis: all }).map_err(|e| e.to_string())?;
    let text = format!(
        "# Friction baselines of linegate's condition monitoring, written by the gateway when an\n\
         # axis learns one. Delete an axis' table (or send its relearn command) to learn it again.\n\n{body}"
    );
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, text).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("linegate-baseline-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn the_default_file_is_beside_the_configuration() {
        assert_eq!(
            default_path(Path::new("/etc/linegate/gateway.toml")),
            PathBuf::from("/etc/linegate/gateway.baseline.toml")
        );
    }

    #[test]
    fn baselines_written_are_read_back_and_other_axes_kept() {
        let d = dir("rw");
        let p = d.join("line.baseline.toml");
        assert!(read(&p).unwrap().is_empty(), "no file: no baselines");
        let rec = |s| Recorded {
            sliding_nm: s,
            viscous_nm_s_rad: 0.02,
            recorded_unix_s: 7,
        };
        write(&p, &BTreeMap::from([("old".to_string(), rec(0.5))])).unwrap();
        write(&p, &BTreeMap::from([("infeed".to_string(), rec(0.35))])).unwrap();
        let got = read(&p).unwrap();
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(got["infeed"], rec(0.35));
        assert_eq!(got["old"], rec(0.5));
    }

    #[test]
    fn a_broken_file_is_named() {
        let d = dir("bad");
        let p = d.join("b.toml");
        std::fs::write(&p, "[axis.infeed]\nsliding_nm = \"a lot\"\n").unwrap();
        let e = read(&p).unwrap_err();
        assert!(e.contains("sliding_nm"), "{e}");
        std::fs::write(
            &p,
            "[axis.infeed]\nsliding_nm = 0.0\nviscous_nm_s_rad = 0.0\n",
        )
        .unwrap();
        let e = read(&p).unwrap_err();
        assert!(e.contains("axis.infeed.sliding_nm is 0"), "{e}");
        std::fs::write(&p, "[axis.infeed]\nsliding = 1.0\n").unwrap();
        assert!(read(&p).unwrap_err().contains("sliding"));
    }
}
