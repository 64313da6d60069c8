//! Strict typing of the configuration: the TOML tree, with the `LINEGATE__...` environment
//! overrides laid over it, deserialized into [`super::file`] without any coercion.
//!
//! - An integer key takes an integer only: `node_id = 1.5`, `node_id = true` and
//!   `node_id = "7"` are errors that name the key, for example
//!   `bus[0].axis[1].node_id: expected an integer, found a float (1.5)`; so is an integer out of
//!   the key's type (`heartbeat_ms = 70000` for a 16-bit key).
//! - A float key takes a float or an integer (`torque_nm = 6` is 6.0: exact, and what a reader
//!   means); a string, a bool and a table do not.
//! - A bool key takes `true` or `false`; a string key a string.
//!
//! An environment variable is a string by nature, so it is parsed by the type of the key it
//! overrides, when that key is deserialized: for a string key the text is the value as it is;
//! for any other key the text must be a TOML value literal of that type (`1e-3`, `nan`, `true`,
//! `["10.0.0.0/8"]`). The same errors follow, with the variable named. `LINEGATE__A__B__C` sets
//! `a.b.c` (lowercased); a number between two `__` indexes an array of tables already in the
//! file (`LINEGATE__BUS__0__INTERFACE=can1`); an array element cannot be added from the
//! environment. An unknown key is refused as in the file.
use std::collections::BTreeMap;
use std::fmt;

use serde::de::{self, DeserializeSeed, IntoDeserializer, MapAccess, SeqAccess, Visitor};

/// Prefix (with its separator) of the variables that override keys.
pub const ENV_PREFIX: &str = "LINEGATE__";

/// The configuration tree: the file's values, and the environment's texts still to be parsed
/// by the type of their key.
#[derive(Debug, Clone, PartialEq)]
pub enum Node {
    /// A string, integer, float, bool or date-time of the file.
    Scalar(toml::Value),
    Array(Vec<Node>),
    Table(BTreeMap<String, Node>),
    /// The text of environment variable `var`.
    Env {
        var: String,
        text: String,
    },
}

impl From<toml::Value> for Node {
    fn from(v: toml::Value) -> Self {
        match v {
            toml::Value::Array(a) => Node::Array(a.into_iter().map(Node::from).collect()),
            toml::Value::Table(t) => Node::from(t),
            other => Node::Scalar(other),
        }
    }
}

impl From<toml::Table> for Node {
    fn from(t: toml::Table) -> Self {
        Node::Table(t.into_iter().map(|(k, v)| (k, Node::from(v))).collect())
    }
}

/// An error of typing, with the key (`bus[0].axis[1].node_id`) and the environment variable
/// that set it, if one did.
#[derive(Debug, Clone, PartialEq)]
pub struct Error {
    pub key: String,
    pub message: String,
    pub var: Option<String>,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.key.is_empty() {
            write!(f, "{}: ", self.key)?;
        }
        f.write_str(&self.message)?;
        if let Some(var) = &self.var {
            write!(f, " (from the environment: {var})")?;
        }
        Ok(())
    }
}

impl std::error::Error for Error {}

impl de::Error for Error {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Error {
            key: String::new(),
            message: msg.to_string(),
            var: None,
        }
    }
}

impl Error {
    /// Gives an error raised below a key (by serde's derived code: a missing or unknown field)
    /// that key, unless it has one already.
    fn at(mut self, key: &str, var: &Option<String>) -> Self {
        if self.key.is_empty() {
            self.key = key.to_string();
            if self.var.is_none() {
                self.var = var.clone();
            }
        }
        self
    }
}

fn child_key(parent: &str, key: &str) -> String {
    if parent.is_empty() {
        key.to_string()
    } else {
        format!("{parent}.{key}")
    }
}

/// A short description of a value for an error: `a float (1.5)`, `a string ("7")`.
fn found(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => {
            let mut shown: String = s.chars().take(40).collect();
            if shown.len() < s.len() {
                shown.push_str("...");
            }
            if s.is_empty() {
                "an empty string".into()
            } else {
                format!("a string ({shown:?})")
            }
        }
        toml::Value::Integer(i) => format!("an integer ({i})"),
        toml::Value::Float(x) => format!("a float ({x})"),
        toml::Value::Boolean(b) => format!("a boolean ({b})"),
        toml::Value::Datetime(d) => format!("a date-time ({d})"),
        toml::Value::Array(_) => "an array".into(),
        toml::Value::Table(_) => "a table".into(),
    }
}

fn found_node(n: &Node) -> String {
    match n {
        Node::Scalar(v) => found(v),
        Node::Array(_) => "an array".into(),
        Node::Table(_) => "a table".into(),
        Node::Env { text, .. } => found(&toml::Value::String(text.clone())),
    }
}

/// The text of an environment variable as a TOML value literal, if it is one.
fn literal(text: &str) -> Option<toml::Value> {
    // As the right-hand side of a one-key document; a text that adds keys or tables is not a
    // literal.
    let doc: toml::Table = toml::from_str(&format!("v = {text}")).ok()?;
    if doc.len() != 1 {
        return None;
    }
    doc.into_iter().next().map(|(_, v)| v)
}

/// Lays the `LINEGATE__...` variables of `vars` (name, value) over `root`. Variables are
/// applied in name order; others are ignored. Returns the keys set, with their variables.
pub fn overlay_env(
    root: &mut Node,
    vars: impl IntoIterator<Item = (String, String)>,
) -> Result<Vec<(String, String)>, Error> {
    let mut vars: Vec<(String, String)> = vars
        .into_iter()
        .filter(|(k, _)| k.starts_with(ENV_PREFIX))
        .collect();
    vars.sort();
    let mut set = Vec::new();
    for (var, text) in vars {
        let key = overlay_one(root, &var, text)?;
        set.push((key, var));
    }
    Ok(set)
}

fn overlay_one(root: &mut Node, var: &str, text: String) -> Result<String, Error> {
    let refuse = |key: &str, message: String| Error {
        key: key.to_string(),
        message,
        var: Some(var.to_string()),
    };
    let segments: Vec<String> = var[ENV_PREFIX.len()..]
        .split("__")
        .map(str::to_lowercase)
        .collect();
    if segments.iter().any(|s| s.is_empty()) {
        return Err(refuse(
            "",
            "names no key: write LINEGATE__SECTION__KEY, levels separated by `__`".into(),
        ));
    }
    let mut node = root;
    let mut key = String::new();
    let last = segments.len() - 1;
    for (i, seg) in segments.iter().enumerate() {
        node = match node {
            Node::Table(t) => {
                key = child_key(&key, seg);
                if i == last {
                    t.insert(
                        seg.clone(),
                        Node::Env {
                            var: var.to_string(),
                            text,
                        },
                    );
                    return Ok(key);
                }
                t.entry(seg.clone())
                    .or_insert_with(|| Node::Table(BTreeMap::new()))
            }
            Node::Array(a) => {
                let len = a.len();
                let Some(elem) = seg.parse::<usize>().ok().and_then(|n| a.get_mut(n)) else {
                    return Err(refuse(
                        &key,
                        format!(
                            "has {len} element(s) in the file and {seg:?} is not the index of one: the environment sets keys of the elements the file has, it adds none"
                        ),
                    ));
                };
                key = format!("{key}[{seg}]");
                if i == last {
                    *elem = Node::Env {
                        var: var.to_string(),
                        text,
                    };
                    return Ok(key);
                }
                elem
            }
            other => {
                return Err(refuse(
                    &key,
                    format!(
                        "is {}, not a table: it has no key {seg:?}",
                        found_node(other)
                    ),
                ))
            }
        };
    }
    unreachable!("the last segment returns")
}

/// Deserializes `T` from the tree, strictly.
pub fn from_node<T: de::DeserializeOwned>(root: Node) -> Result<T, Error> {
    T::deserialize(De {
        node: root,
        key: String::new(),
        var: None,
    })
}

/// A deserializer of one node, knowing its key.
struct De {
    node: Node,
    key: String,
    /// The environment variable this node (or the literal it is part of) came from.
    var: Option<String>,
}

impl De {
    fn err(&self, message: String) -> Error {
        Error {
            key: self.key.clone(),
            message,
            var: self.var.clone(),
        }
    }

    /// The node with an environment text parsed for a key that is not a string: a TOML
    /// literal, or the text as a string (which the caller then refuses by type).
    fn typed(self) -> De {
        match self.node {
            Node::Env { var, text } => De {
                node: Node::from(literal(&text).unwrap_or(toml::Value::String(text))),
                key: self.key,
                var: Some(var),
            },
            node => De { node, ..self },
        }
    }

    /// The scalar of a non-string key, or an error naming what was found instead.
    fn scalar(self, expected: &str) -> Result<(toml::Value, De), Error> {
        let d = self.typed();
        match d.node {
            Node::Scalar(ref v) => {
                let v = v.clone();
                Ok((v, d))
            }
            ref other => Err(d.err(format!("expected {expected}, found {}", found_node(other)))),
        }
    }

    fn integer<T: TryFrom<i64> + fmt::Display>(self, min: T, max: T) -> Result<(T, De), Error> {
        let (v, d) = self.scalar("an integer")?;
        match v {
            toml::Value::Integer(i) => match T::try_from(i) {
                Ok(x) => Ok((x, d)),
                Err(_) => Err(d.err(format!(
                    "expected an integer from {min} to {max}, found {i}"
                ))),
            },
            other => Err(d.err(format!("expected an integer, found {}", found(&other)))),
        }
    }
}

macro_rules! de_integer {
    ($($method:ident $t:ty => $visit:ident;)*) => {$(
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
            let (x, d) = self.integer::<$t>(<$t>::MIN, <$t>::MAX)?;
            visitor.$visit(x).map_err(|e: Error| e.at(&d.key, &d.var))
        }
    )*};
}

impl<'de> de::Deserializer<'de> for De {
    type Error = Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        let (key, var) = (self.key.clone(), self.var.clone());
        match self.node {
            Node::Scalar(toml::Value::String(s)) => visitor.visit_string(s),
            Node::Scalar(toml::Value::Integer(i)) => visitor.visit_i64(i),
            Node::Scalar(toml::Value::Float(x)) => visitor.visit_f64(x),
            Node::Scalar(toml::Value::Boolean(b)) => visitor.visit_bool(b),
            Node::Scalar(toml::Value::Datetime(d)) => visitor.visit_string(d.to_string()),
            Node::Scalar(v) => De {
                node: Node::from(v),
                key: key.clone(),
                var: var.clone(),
            }
            .deserialize_any(visitor),
            Node::Env { text, .. } => visitor.visit_string(text),
            Node::Array(_) => self.deserialize_seq(visitor),
            Node::Table(_) => self.deserialize_map(visitor),
        }
        .map_err(|e: Error| e.at(&key, &var))
    }

    fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        let (v, d) = self.scalar("true or false")?;
        match v {
            toml::Value::Boolean(b) => visitor
                .visit_bool(b)
                .map_err(|e: Error| e.at(&d.key, &d.var)),
            other => Err(d.err(format!("expected true or false, found {}", found(&other)))),
        }
    }

    de_integer! {
        deserialize_i8 i8 => visit_i8;
        deserialize_i16 i16 => visit_i16;
        deserialize_i32 i32 => visit_i32;
        deserialize_i64 i64 => visit_i64;
        deserialize_u8 u8 => visit_u8;
        deserialize_u16 u16 => visit_u16;
        deserialize_u32 u32 => visit_u32;
        deserialize_u64 u64 => visit_u64;
    }

    fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        self.deserialize_f64(visitor)
    }

    fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        let (v, d) = self.scalar("a number")?;
        let x = match v {
            toml::Value::Float(x) => x,
            // An integer where a float belongs is that number (exact below 2^53, and every
            // float key has a range far below that).
            toml::Value::Integer(i) => i as f64,
            other => return Err(d.err(format!("expected a number, found {}", found(&other)))),
        };
        visitor
            .visit_f64(x)
            .map_err(|e: Error| e.at(&d.key, &d.var))
    }

    fn deserialize_char<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        self.deserialize_string(visitor)
    }

    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        self.deserialize_string(visitor)
    }

    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        let (key, var) = (self.key.clone(), self.var.clone());
        match self.node {
            Node::Scalar(toml::Value::String(s)) => visitor.visit_string(s),
            // A string key takes the variable's text as it is.
            Node::Env { var, text } => visitor
                .visit_string(text)
                .map_err(|e: Error| e.at(&key, &Some(var))),
            ref other => Err(self.err(format!("expected a string, found {}", found_node(other)))),
        }
        .map_err(|e: Error| e.at(&key, &var))
    }

    fn deserialize_bytes<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, Error> {
        Err(self.err("bytes are not a configuration type".into()))
    }

    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        self.deserialize_bytes(visitor)
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        // TOML has no null: a key that is there is `Some`.
        visitor.visit_some(self)
    }

    fn deserialize_unit<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, Error> {
        Err(self.err("a unit value is not a configuration type".into()))
    }

    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Error> {
        self.deserialize_unit(visitor)
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Error> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        let d = self.typed();
        let (key, var) = (d.key.clone(), d.var.clone());
        match d.node {
            Node::Array(items) => visitor.visit_seq(Seq {
                items: items.into_iter().enumerate(),
                key: key.clone(),
                var: var.clone(),
            }),
            ref other => Err(d.err(format!("expected an array, found {}", found_node(other)))),
        }
        .map_err(|e: Error| e.at(&key, &var))
    }

    fn deserialize_tuple<V: Visitor<'de>>(
        self,
        _len: usize,
        visitor: V,
    ) -> Result<V::Value, Error> {
        self.deserialize_seq(visitor)
    }

    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _len: usize,
        visitor: V,
    ) -> Result<V::Value, Error> {
        self.deserialize_seq(visitor)
    }

    fn deserialize_map<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        let d = self.typed();
        let (key, var) = (d.key.clone(), d.var.clone());
        match d.node {
            Node::Table(entries) => visitor.visit_map(Map {
                entries: entries.into_iter(),
                pending: None,
                key: key.clone(),
                var: var.clone(),
            }),
            ref other => Err(d.err(format!("expected a table, found {}", found_node(other)))),
        }
        .map_err(|e: Error| e.at(&key, &var))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Error> {
        self.deserialize_map(visitor)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Error> {
        let (key, var) = (self.key.clone(), self.var.clone());
        match self.node {
            Node::Scalar(toml::Value::String(s)) | Node::Env { text: s, .. } => {
                visitor.visit_enum(IntoDeserializer::<Error>::into_deserializer(s))
            }
            ref other => Err(self.err(format!("expected a string, found {}", found_node(other)))),
        }
        .map_err(|e: Error| e.at(&key, &var))
    }

    fn deserialize_identifier<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        self.deserialize_string(visitor)
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Error> {
        visitor.visit_unit()
    }
}

struct Seq {
    items: std::iter::Enumerate<std::vec::IntoIter<Node>>,
    key: String,
    var: Option<String>,
}

impl<'de> SeqAccess<'de> for Seq {
    type Error = Error;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Error> {
        let Some((i, node)) = self.items.next() else {
            return Ok(None);
        };
        seed.deserialize(De {
            node,
            key: format!("{}[{i}]", self.key),
            var: self.var.clone(),
        })
        .map(Some)
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.items.len())
    }
}

struct Map {
    entries: std::collections::btree_map::IntoIter<String, Node>,
    pending: Option<(String, Node)>,
    key: String,
    var: Option<String>,
}

impl<'de> MapAccess<'de> for Map {
    type Error = Error;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Error> {
        let Some((k, node)) = self.entries.next() else {
            return Ok(None);
        };
        let key = child_key(&self.key, &k);
        // An unknown key is refused here (deny_unknown_fields): name it, and its variable.
        let var = match &node {
            Node::Env { var, .. } => Some(var.clone()),
            _ => self.var.clone(),
        };
        let id = seed
            .deserialize(IntoDeserializer::<Error>::into_deserializer(k.clone()))
            .map_err(|e: Error| e.at(&key, &var))?;
        self.pending = Some((k, node));
        Ok(Some(id))
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, Error> {
        let (k, node) = self
            .pending
            .take()
            .ok_or_else(|| <Error as de::Error>::custom("a value without its key"))?;
        seed.deserialize(De {
            node,
            key: child_key(&self.key, &k),
            var: self.var.clone(),
        })
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.entries.len())
    }
}
