//! The object dictionary model (CiA 301 §7.4): objects at a 16-bit index with sub-indices,
//! each a typed value with access rights, a PDO-mappable flag, optional limits and a default
//! that may depend on the node-ID (`$NODEID+...`, CiA 306 §4.5.4).

mod data_type;
mod value;

pub use data_type::DataType;
pub use value::Value;

use crate::node_id::NodeId;
use crate::sdo::SdoAbortCode;
use std::collections::BTreeMap;

/// Access type of a sub-object (CiA 301 §7.4.5, CiA 306 `AccessType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AccessType {
    /// Read only.
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
    /// Read and write; mapped into a TPDO (read by the device's process) - CiA 306 `rwr`.
    Rwr,
    /// Read and write; mapped into an RPDO (written by the bus) - CiA 306 `rww`.
    Rww,
    /// Read only, constant value.
    Const,
}

impl AccessType {
    /// Parses the CiA 306 spelling (case-insensitive).
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s.trim().to_ascii_lowercase().as_str() {
            "ro" => AccessType::Ro,
            "wo" => AccessType::Wo,
            "rw" => AccessType::Rw,
            "rwr" => AccessType::Rwr,
            "rww" => AccessType::Rww,
            "const" => AccessType::Const,
            _ => return None,
        })
    }

    /// The CiA 306 spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            AccessType::Ro => "ro",
            AccessType::Wo => "wo",
            AccessType::Rw => "rw",
            AccessType::Rwr => "rwr",
            AccessType::Rww => "rww",
            AccessType::Const => "const",
        }
    }

    /// Readable over SDO.
    pub fn readable(self) -> bool {
        self != AccessType::Wo
    }

    /// Writable over SDO.
    pub fn writable(self) -> bool {
        !matches!(self, AccessType::Ro | AccessType::Const)
    }
}

/// Object code (CiA 301 §7.4.3, Table 42).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
#[allow(missing_docs)]
pub enum ObjectType {
    Null = 0x00,
    Domain = 0x02,
    DefType = 0x05,
    DefStruct = 0x06,
    Var = 0x07,
    Array = 0x08,
    Record = 0x09,
}

impl ObjectType {
    /// From the object code.
    pub fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            0 => ObjectType::Null,
            2 => ObjectType::Domain,
            5 => ObjectType::DefType,
            6 => ObjectType::DefStruct,
            7 => ObjectType::Var,
            8 => ObjectType::Array,
            9 => ObjectType::Record,
            _ => return None,
        })
    }

    /// The CiA 301 name.
    pub fn name(self) -> &'static str {
        match self {
            ObjectType::Null => "NULL",
            ObjectType::Domain => "DOMAIN",
            ObjectType::DefType => "DEFTYPE",
            ObjectType::DefStruct => "DEFSTRUCT",
            ObjectType::Var => "VAR",
            ObjectType::Array => "ARRAY",
            ObjectType::Record => "RECORD",
        }
    }
}

/// A default or configured value, possibly relative to the node-ID (`$NODEID+0x180`).
#[derive(Debug, Clone, PartialEq)]
pub struct DefaultValue {
    /// The value, or the offset to add to the node-ID.
    pub value: Value,
    /// Whether the node-ID is added.
    pub plus_node_id: bool,
}

impl DefaultValue {
    /// A fixed value.
    pub fn fixed(value: Value) -> Self {
        DefaultValue {
            value,
            plus_node_id: false,
        }
    }

    /// The value for a node; `None` node-ID leaves the offset alone. Overflow keeps the offset.
    pub fn resolve(&self, node: Option<NodeId>) -> Value {
        match (self.plus_node_id, node, self.value.as_int()) {
            (true, Some(n), Some(v)) => {
                Value::from_int(self.value.data_type(), v + i128::from(n.raw()))
                    .unwrap_or_else(|| self.value.clone())
            }
            _ => self.value.clone(),
        }
    }
}

impl core::fmt::Display for DefaultValue {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.plus_node_id {
            write!(f, "$NODEID+{}", self.value)
        } else {
            write!(f, "{}", self.value)
        }
    }
}

/// One sub-index of an object (for a VAR, sub-index 0 is the variable itself).
#[derive(Debug, Clone, PartialEq)]
pub struct SubObject {
    /// `ParameterName`.
    pub name: String,
    /// Data type.
    pub data_type: DataType,
    /// Access type.
    pub access: AccessType,
    /// May be mapped into a PDO.
    pub pdo_mappable: bool,
    /// Lowest allowed value.
    pub low_limit: Option<Value>,
    /// Highest allowed value.
    pub high_limit: Option<Value>,
    /// `DefaultValue`.
    pub default: Option<DefaultValue>,
    /// `ParameterValue` (DCF): the configured value.
    pub parameter_value: Option<DefaultValue>,
    /// The current value.
    pub value: Value,
}

impl SubObject {
    /// A sub-object with a zero value and no limits.
    pub fn new(name: impl Into<String>, data_type: DataType, access: AccessType) -> Self {
        SubObject {
            name: name.into(),
            data_type,
            access,
            pdo_mappable: false,
            low_limit: None,
            high_limit: None,
            default: None,
            parameter_value: None,
            value: Value::zero(data_type),
        }
    }

    /// Builder: sets default and current value.
    pub fn with_default(mut self, v: Value) -> Self {
        self.value = v.clone();
        self.default = Some(DefaultValue::fixed(v));
        self
    }

    /// Builder: sets a `$NODEID+offset` default (the current value is resolved later).
    pub fn with_node_default(mut self, offset: Value) -> Self {
        self.value = offset.clone();
        self.default = Some(DefaultValue {
            value: offset,
            plus_node_id: true,
        });
        self
    }

    /// Builder: PDO-mappable.
    pub fn mappable(mut self) -> Self {
        self.pdo_mappable = true;
        self
    }

    /// Builder: limits.
    pub fn with_limits(mut self, low: Value, high: Value) -> Self {
        self.low_limit = Some(low);
        self.high_limit = Some(high);
        self
    }

    /// Checks that `v` lies within the limits (CiA 301 aborts 0609 0031h / 0609 0032h).
    pub fn check_limits(&self, v: &Value) -> Result<(), SdoAbortCode> {
        let (Some(x), lo, hi) = (v.as_f64(), &self.low_limit, &self.high_limit) else {
            return Ok(());
        };
        if let Some(Some(h)) = hi.as_ref().map(Value::as_f64) {
            if x > h {
                return Err(SdoAbortCode::ValueTooHigh);
            }
        }
        if let Some(Some(l)) = lo.as_ref().map(Value::as_f64) {
            if x < l {
                return Err(SdoAbortCode::ValueTooLow);
            }
        }
        Ok(())
    }

    /// Decodes `data` into this sub-object's type, checking length and limits.
    pub fn decode(&self, data: &[u8]) -> Result<Value, SdoAbortCode> {
        if let Some(n) = self.data_type.bytes() {
            if data.len() != n {
                return Err(SdoAbortCode::LengthMismatch);
            }
        }
        let v = Value::from_bytes(self.data_type, data).ok_or(SdoAbortCode::LengthMismatch)?;
        self.check_limits(&v)?;
        Ok(v)
    }
}

/// An object at one index.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// The 16-bit index.
    pub index: u16,
    /// `ParameterName`.
    pub name: String,
    /// Object code.
    pub object_type: ObjectType,
    /// The sub-objects by sub-index.
    pub subs: BTreeMap<u8, SubObject>,
}

impl Object {
    /// A VAR: one value at sub-index 0.
    pub fn var(index: u16, sub: SubObject) -> Self {
        let mut subs = BTreeMap::new();
        let name = sub.name.clone();
        subs.insert(0, sub);
        Object {
            index,
            name,
            object_type: ObjectType::Var,
            subs,
        }
    }

    /// A RECORD or ARRAY with the given sub-objects; sub-index 0 ("highest sub-index
    /// supported", UNSIGNED8) is added when missing.
    pub fn compound(
        index: u16,
        name: impl Into<String>,
        object_type: ObjectType,
        subs: impl IntoIterator<Item = (u8, SubObject)>,
    ) -> Self {
        let mut subs: BTreeMap<u8, SubObject> = subs.into_iter().collect();
        let highest = subs.keys().next_back().copied().unwrap_or(0);
        subs.entry(0).or_insert_with(|| {
            SubObject::new(
                "Highest sub-index supported",
                DataType::Unsigned8,
                AccessType::Ro,
            )
            .with_default(Value::Unsigned8(highest))
        });
        Object {
            index,
            name: name.into(),
            object_type,
            subs,
        }
    }
}

/// The object dictionary of one node.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObjectDictionary {
    objects: BTreeMap<u16, Object>,
    node_id: Option<NodeId>,
}

/// Read and write access to a dictionary over SDO, with CiA 301 abort codes as errors. The
/// plain [`ObjectDictionary`] implements it with its access rights, lengths and limits; a
/// device wraps it to add rules of its own (PDO mapping, NMT state).
pub trait ObjectAccess {
    /// Reads the transfer syntax of a sub-object.
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoAbortCode>;
    /// Writes a sub-object from its transfer syntax.
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode>;
    /// Checks, at the start of a multi-frame download, that a write of `size` bytes (if the
    /// client indicated it) can succeed, so the server aborts before the data is sent.
    fn prepare_write(
        &mut self,
        index: u16,
        sub: u8,
        size: Option<usize>,
    ) -> Result<(), SdoAbortCode> {
        let _ = (index, sub, size);
        Ok(())
    }

    /// The size in bytes of a fixed-size entry, used for an expedited download that does
    /// not indicate its size (CiA 301 §7.2.4.3.3, e=1 s=0).
    fn data_size(&self, index: u16, sub: u8) -> Option<usize> {
        let _ = (index, sub);
        None
    }
}

impl ObjectDictionary {
    /// An empty dictionary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds or replaces an object.
    pub fn insert(&mut self, object: Object) {
        self.objects.insert(object.index, object);
    }

    /// The object at `index`.
    pub fn object(&self, index: u16) -> Option<&Object> {
        self.objects.get(&index)
    }

    /// Mutable object.
    pub fn object_mut(&mut self, index: u16) -> Option<&mut Object> {
        self.objects.get_mut(&index)
    }

    /// All objects in index order.
    pub fn objects(&self) -> impl Iterator<Item = &Object> {
        self.objects.values()
    }

    /// Number of objects.
    pub fn len(&self) -> usize {
        self.objects.len()
    }

    /// Whether there is no object.
    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// The node-ID used for `$NODEID` defaults, if set.
    pub fn node_id(&self) -> Option<NodeId> {
        self.node_id
    }

    /// Sets the node-ID and resets every value to its configured value (DCF `ParameterValue`)
    /// or default, with `$NODEID` resolved (CiA 301 §7.3.2.2.2 reset application).
    pub fn set_node_id(&mut self, node: NodeId) {
        self.node_id = Some(node);
        self.reset_values(|_| true);
    }

    /// Resets the values of the objects whose index satisfies `which` (e.g. 1000h..1FFFh for
    /// reset communication) to their configured or default values.
    pub fn reset_values(&mut self, which: impl Fn(u16) -> bool) {
        let node = self.node_id;
        for obj in self.objects.values_mut().filter(|o| which(o.index)) {
            for sub in obj.subs.values_mut() {
                if let Some(d) = sub.parameter_value.as_ref().or(sub.default.as_ref()) {
                    let v = d.resolve(node);
                    if v.data_type() == sub.data_type {
                        sub.value = v;
                    }
                }
            }
        }
    }

    /// The sub-object, with the abort code a server sends when it is missing.
    pub fn sub(&self, index: u16, sub: u8) -> Result<&SubObject, SdoAbortCode> {
        let obj = self
            .objects
            .get(&index)
            .ok_or(SdoAbortCode::ObjectDoesNotExist)?;
        obj.subs.get(&sub).ok_or(SdoAbortCode::SubIndexDoesNotExist)
    }

    /// Mutable sub-object.
    pub fn sub_mut(&mut self, index: u16, sub: u8) -> Result<&mut SubObject, SdoAbortCode> {
        let obj = self
            .objects
            .get_mut(&index)
            .ok_or(SdoAbortCode::ObjectDoesNotExist)?;
        obj.subs
            .get_mut(&sub)
            .ok_or(SdoAbortCode::SubIndexDoesNotExist)
    }

    /// The current value.
    pub fn value(&self, index: u16, sub: u8) -> Option<&Value> {
        self.sub(index, sub).ok().map(|s| &s.value)
    }

    /// The current value as an integer.
    pub fn int(&self, index: u16, sub: u8) -> Option<i128> {
        self.value(index, sub).and_then(Value::as_int)
    }

    /// The current value as `u32` (for UNSIGNED8/16/32 parameters).
    pub fn u32(&self, index: u16, sub: u8) -> Option<u32> {
        self.int(index, sub).and_then(|v| u32::try_from(v).ok())
    }

    /// Sets a value locally (the application's side: no access check, type must match).
    pub fn set(&mut self, index: u16, sub: u8, value: Value) -> Result<(), SdoAbortCode> {
        let s = self.sub_mut(index, sub)?;
        if s.data_type != value.data_type() {
            return Err(SdoAbortCode::LengthMismatch);
        }
        s.value = value;
        Ok(())
    }

    /// Sets an integer value locally, converting to the sub-object's type.
    pub fn set_int(&mut self, index: u16, sub: u8, v: i128) -> Result<(), SdoAbortCode> {
        let s = self.sub_mut(index, sub)?;
        s.value = Value::from_int(s.data_type, v).ok_or(SdoAbortCode::InvalidValue)?;
        Ok(())
    }
}

impl ObjectAccess for ObjectDictionary {
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoAbortCode> {
        let s = self.sub(index, sub)?;
        if !s.access.readable() {
            return Err(SdoAbortCode::WriteOnly);
        }
        Ok(s.value.to_bytes())
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        let s = self.sub_mut(index, sub)?;
        if !s.access.writable() {
            return Err(SdoAbortCode::ReadOnly);
        }
        s.value = s.decode(data)?;
        Ok(())
    }

    fn prepare_write(
        &mut self,
        index: u16,
        sub: u8,
        size: Option<usize>,
    ) -> Result<(), SdoAbortCode> {
        let s = self.sub(index, sub)?;
        if !s.access.writable() {
            return Err(SdoAbortCode::ReadOnly);
        }
        match (s.data_type.bytes(), size) {
            (Some(n), Some(m)) if n != m => Err(SdoAbortCode::LengthMismatch),
            _ => Ok(()),
        }
    }

    fn data_size(&self, index: u16, sub: u8) -> Option<usize> {
        self.sub(index, sub).ok().and_then(|s| s.data_type.bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(Object::var(
            0x1000,
            SubObject::new("Device type", DataType::Unsigned32, AccessType::Ro)
                .with_default(Value::Unsigned32(0x0002_0192)),
        ));
        od.insert(Object::var(
            0x1014,
            SubObject::new("COB-ID EMCY", DataType::Unsigned32, AccessType::Rw)
                .with_node_default(Value::Unsigned32(0x80)),
        ));
        od.insert(Object::var(
            0x2000,
            SubObject::new("limited", DataType::Integer16, AccessType::Rw)
                .with_limits(Value::Integer16(-10), Value::Integer16(10)),
        ));
        od
    }

    #[test]
    fn node_id_defaults_resolve() {
        let mut od = od();
        od.set_node_id(NodeId::new(5).unwrap());
        assert_eq!(od.u32(0x1014, 0), Some(0x85));
    }

    #[test]
    fn access_length_and_limits() {
        let mut od = od();
        assert_eq!(od.write(0x1000, 0, &[0; 4]), Err(SdoAbortCode::ReadOnly));
        assert_eq!(
            od.write(0x1001, 0, &[0]),
            Err(SdoAbortCode::ObjectDoesNotExist)
        );
        assert_eq!(
            od.write(0x1000, 1, &[0]),
            Err(SdoAbortCode::SubIndexDoesNotExist)
        );
        assert_eq!(od.write(0x2000, 0, &[1]), Err(SdoAbortCode::LengthMismatch));
        assert_eq!(
            od.write(0x2000, 0, &[1, 0, 0]),
            Err(SdoAbortCode::LengthMismatch)
        );
        assert_eq!(
            od.prepare_write(0x2000, 0, Some(4)),
            Err(SdoAbortCode::LengthMismatch)
        );
        assert_eq!(
            od.prepare_write(0x1000, 0, None),
            Err(SdoAbortCode::ReadOnly)
        );
        assert_eq!(
            od.write(0x2000, 0, &[11, 0]),
            Err(SdoAbortCode::ValueTooHigh)
        );
        assert_eq!(
            od.write(0x2000, 0, &(-11i16).to_le_bytes()),
            Err(SdoAbortCode::ValueTooLow)
        );
        assert_eq!(od.write(0x2000, 0, &[3, 0]), Ok(()));
        assert_eq!(od.read(0x2000, 0), Ok(vec![3, 0]));
    }
}
