//! The rendering of the register map: its rows, as the README's Markdown table. The formats for
//! PLC tools build on the same rows: [`super::export`] (CSV) and [`super::plcopen`] (CODESYS).
use std::fmt::Write as _;

use super::layout::{Access, Table};
use super::map::RegisterMap;

impl RegisterMap {
    /// The columns of every register, in the order of the CSV header, unescaped.
    fn rows(&self) -> impl Iterator<Item = [String; 9]> + '_ {
        self.registers().iter().map(|r| {
            [
                r.name.clone(),
                table_name(r.table).to_string(),
                r.address.to_string(),
                r.ty.count().to_string(),
                r.ty.name().to_string(),
                r.scale.map(|s| s.to_string()).unwrap_or_default(),
                r.unit.clone(),
                access_name(r.access).to_string(),
                r.description.clone(),
            ]
        })
    }

    /// The map as a Markdown table.
    pub fn to_markdown(&self) -> String {
        let mut out = String::from("| name | table | address | count | type | scale | unit | access | description |\n|---|---|---|---|---|---|---|---|---|\n");
        for [name, rest @ ..] in self.rows() {
            let rest: Vec<String> = rest.iter().map(|f| f.replace('|', "\\|")).collect();
            let _ = writeln!(out, "| `{name}` | {} |", rest.join(" | "));
        }
        out
    }
}

pub(crate) fn table_name(t: Table) -> &'static str {
    match t {
        Table::Holding => "holding",
        Table::Input => "input",
    }
}

pub(crate) fn access_name(a: Access) -> &'static str {
    match a {
        Access::ReadWrite => "rw",
        Access::ReadOnly => "r",
    }
}
