//! The dynamic value every decoder (CDR, JSON) produces.

use std::sync::Arc;

/// A decoded message or part of one. CDR and JSON channels decode to the same shapes: a message
/// is a [`Value::Struct`] with fields in schema (or JSON object) order.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// JSON `null` (CDR never produces it).
    Null,
    /// `bool`.
    Bool(bool),
    /// Signed integers (`int8`..`int64`).
    Int(i64),
    /// Unsigned integers (`uint8`..`uint64`, `byte`, `char`).
    UInt(u64),
    /// `float32` (widened) and `float64`.
    Float(f64),
    /// `string` and `wstring`.
    String(String),
    /// Fixed arrays, bounded and unbounded sequences, JSON arrays.
    Array(Vec<Value>),
    /// A message: field names and values in order.
    Struct(Vec<(Arc<str>, Value)>),
}

impl Value {
    /// The field `name` of a struct, if this is a struct and has it.
    pub fn field(&self, name: &str) -> Option<&Value> {
        match self {
            Value::Struct(fields) => fields.iter().find(|(n, _)| &**n == name).map(|(_, v)| v),
            _ => None,
        }
    }

    /// Follows a dotted path (`pose.position.x`; a numeric segment indexes an array).
    pub fn path(&self, path: &str) -> Option<&Value> {
        let mut cur = self;
        for seg in path.split('.').filter(|s| !s.is_empty()) {
            cur = match cur {
                Value::Array(items) => items.get(seg.parse::<usize>().ok()?)?,
                _ => cur.field(seg)?,
            };
        }
        Some(cur)
    }

    /// This value as a float, if it is numeric or boolean.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Bool(b) => Some(if b { 1.0 } else { 0.0 }),
            Value::Int(i) => Some(i as f64),
            Value::UInt(u) => Some(u as f64),
            Value::Float(f) => Some(f),
            _ => None,
        }
    }

    /// This value as an integer, if it is an integer (or an integral float).
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Value::Int(i) => Some(i),
            Value::UInt(u) => i64::try_from(u).ok(),
            Value::Float(f) if f.fract() == 0.0 && f.abs() < 9.0e15 => Some(f as i64),
            _ => None,
        }
    }

    /// This value as a string slice, if it is a string.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::String(s) => Some(s),
            _ => None,
        }
    }

    /// Appends this value flattened to floats: a number gives one, an array or struct gives all
    /// its numeric leaves in order. Returns false if a non-numeric leaf was met.
    pub fn flatten_f64(&self, out: &mut Vec<f64>) -> bool {
        match self {
            Value::Array(items) => items.iter().all(|v| v.flatten_f64(out)),
            Value::Struct(fields) => fields.iter().all(|(_, v)| v.flatten_f64(out)),
            v => match v.as_f64() {
                Some(f) => {
                    out.push(f);
                    true
                }
                None => false,
            },
        }
    }

    /// Converts to `serde_json::Value` (non-finite floats become strings, as JSON has none).
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::Value as J;
        match self {
            Value::Null => J::Null,
            Value::Bool(b) => J::Bool(*b),
            Value::Int(i) => J::from(*i),
            Value::UInt(u) => J::from(*u),
            Value::Float(f) => serde_json::Number::from_f64(*f)
                .map(J::Number)
                .unwrap_or_else(|| J::String(f.to_string())),
            Value::String(s) => J::String(s.clone()),
            Value::Array(items) => J::Array(items.iter().map(Value::to_json).collect()),
            Value::Struct(fields) => J::Object(
                fields
                    .iter()
                    .map(|(k, v)| (k.to_string(), v.to_json()))
                    .collect(),
            ),
        }
    }

    /// Converts from `serde_json::Value` (what JSON-encoded channels decode to).
    pub fn from_json(json: &serde_json::Value) -> Value {
        use serde_json::Value as J;
        match json {
            J::Null => Value::Null,
            J::Bool(b) => Value::Bool(*b),
            J::Number(n) => {
                if let Some(u) = n.as_u64() {
                    Value::UInt(u)
                } else if let Some(i) = n.as_i64() {
                    Value::Int(i)
                } else {
                    Value::Float(n.as_f64().unwrap_or(f64::NAN))
                }
            }
            J::String(s) => Value::String(s.clone()),
            J::Array(items) => Value::Array(items.iter().map(Value::from_json).collect()),
            J::Object(map) => Value::Struct(
                map.iter()
                    .map(|(k, v)| (Arc::<str>::from(k.as_str()), Value::from_json(v)))
                    .collect(),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_walks_structs_and_arrays() {
        let v = Value::from_json(&serde_json::json!({"a": {"b": [1.5, 2.5]}}));
        assert_eq!(v.path("a.b.1").and_then(Value::as_f64), Some(2.5));
        assert_eq!(v.path("a.c"), None);
        let mut out = Vec::new();
        assert!(v.flatten_f64(&mut out));
        assert_eq!(out, vec![1.5, 2.5]);
    }
}
