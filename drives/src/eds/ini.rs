//! The INI syntax of CiA 306 §4: `[section]` headers, `key=value` entries, `;` comments.
//! Section and key names are case-insensitive.

use super::error::{EdsError, EdsErrorKind};
use std::collections::BTreeMap;

/// One `key=value` with its line.
#[derive(Debug, Clone)]
pub(crate) struct Entry {
    pub key: String,
    pub value: String,
    pub line: usize,
}

/// One section with its entries in file order.
#[derive(Debug, Clone)]
pub(crate) struct Section {
    /// As written.
    pub name: String,
    pub line: usize,
    pub entries: Vec<Entry>,
}

impl Section {
    /// The entry for `key` (case-insensitive).
    pub fn get(&self, key: &str) -> Option<&Entry> {
        self.entries
            .iter()
            .find(|e| e.key.eq_ignore_ascii_case(key))
    }

    /// An error about this section.
    pub fn error(&self, key: Option<&Entry>, kind: EdsErrorKind) -> EdsError {
        EdsError {
            line: key.map_or(self.line, |e| e.line),
            section: self.name.clone(),
            key: key.map(|e| e.key.clone()),
            kind,
        }
    }

    /// An error about a missing key.
    pub fn missing(&self, key: &str) -> EdsError {
        EdsError {
            line: self.line,
            section: self.name.clone(),
            key: Some(key.to_string()),
            kind: EdsErrorKind::MissingKey,
        }
    }
}

/// Sections by upper-cased name, and their order.
#[derive(Debug, Default)]
pub(crate) struct Ini {
    pub sections: BTreeMap<String, Section>,
}

impl Ini {
    pub fn parse(text: &str) -> Result<Ini, EdsError> {
        let mut ini = Ini::default();
        let mut current: Option<String> = None;
        for (i, raw) in text.split('\n').enumerate() {
            let line = i + 1;
            let l = raw.trim_matches(|c: char| c.is_whitespace() || c == '\u{feff}');
            if l.is_empty() || l.starts_with(';') || l.starts_with('#') {
                continue;
            }
            let section = current
                .as_ref()
                .and_then(|c| ini.sections.get(c))
                .map(|s| s.name.clone())
                .unwrap_or_default();
            let err = |kind| EdsError {
                line,
                section: section.clone(),
                key: None,
                kind,
            };
            if let Some(rest) = l.strip_prefix('[') {
                let Some(name) = rest.strip_suffix(']') else {
                    return Err(err(EdsErrorKind::Syntax(l.to_string())));
                };
                let name = name.trim();
                if name.is_empty() {
                    return Err(err(EdsErrorKind::Syntax(l.to_string())));
                }
                let upper = name.to_ascii_uppercase();
                if let Some(s) = ini.sections.get(&upper) {
                    let first = s.line;
                    return Err(EdsError {
                        line,
                        section: name.to_string(),
                        key: None,
                        kind: EdsErrorKind::DuplicateSection(first),
                    });
                }
                ini.sections.insert(
                    upper.clone(),
                    Section {
                        name: name.to_string(),
                        line,
                        entries: Vec::new(),
                    },
                );
                current = Some(upper);
            } else if let Some((k, v)) = l.split_once('=') {
                let e = err(EdsErrorKind::OutsideSection);
                let Some(sec) = current.as_ref().and_then(|c| ini.sections.get_mut(c)) else {
                    return Err(e);
                };
                let k = k.trim();
                if k.is_empty() {
                    return Err(err(EdsErrorKind::Syntax(l.to_string())));
                }
                sec.entries.push(Entry {
                    key: k.to_string(),
                    value: v.trim().to_string(),
                    line,
                });
            } else {
                return Err(err(EdsErrorKind::Syntax(l.to_string())));
            }
        }
        Ok(ini)
    }

    pub fn get(&self, name: &str) -> Option<&Section> {
        self.sections.get(&name.to_ascii_uppercase())
    }
}
