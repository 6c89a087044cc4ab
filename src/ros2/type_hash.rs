//! ROS 2 type hashes (REP 2011, "RIHS01"): the SHA-256 of a message type's description,
//! which ROS 2 (Iron and later) puts into every topic's identity. rmw_zenoh writes it into
//! each topic's key expression, so a publisher whose hash differs from the subscriber's is
//! not heard at all.
//!
//! The description is built from the `.msg` definitions of [`super::msgs`]: every field's
//! name and type (constants and default values are not part of it), for the type and for
//! each type it refers to, serialised as the JSON that ROS 2's own generator hashes
//! (`{"type_description": …, "referenced_type_descriptions": [… sorted by name]}`, Python's
//! `json.dumps` spacing).

use super::msgs::MsgType;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// `FieldType` ids of `type_description_interfaces` for the primitive types.
fn primitive_id(name: &str) -> Option<u8> {
    Some(match name {
        "int8" => 2,
        "uint8" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "char" => 13,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        _ => return None,
    })
}
/// A nested message type.
const NESTED: u8 = 1;
/// A bounded string (`string<=N`).
const BOUNDED_STRING: u8 = 21;
/// Added to the element's id: a fixed array, a bounded and an unbounded sequence.
const ARRAY: u8 = 48;
const BOUNDED_SEQUENCE: u8 = 96;
const SEQUENCE: u8 = 144;

struct Field {
    name: String,
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested: String,
}

/// `pkg/Type` or `pkg/msg/Type` as `pkg/msg/Type`; a bare `Type` is in `package`.
fn full_name(name: &str, package: &str) -> String {
    match name.split('/').collect::<Vec<_>>().as_slice() {
        [ty] => format!("{package}/msg/{ty}"),
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => name.to_string(),
    }
}

/// The fields of one `.msg` definition (constants left out).
fn fields(definition: &str, package: &str) -> Result<Vec<Field>, String> {
    let mut out = Vec::new();
    for line in definition.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (ty, rest) = line
            .split_once(char::is_whitespace)
            .ok_or_else(|| format!("no field name in '{line}'"))?;
        let rest = rest.trim();
        // `TYPE NAME=VALUE` (or `NAME = VALUE`) is a constant.
        if rest.contains('=') {
            continue;
        }
        let name = rest.split_whitespace().next().unwrap_or(rest).to_string();
        let (element, increment, capacity) = match ty.split_once('[') {
            None => (ty, 0, 0),
            Some((element, bound)) => {
                let bound = bound.trim_end_matches(']');
                if bound.is_empty() {
                    (element, SEQUENCE, 0)
                } else if let Some(n) = bound.strip_prefix("<=") {
                    let n = n.parse().map_err(|_| format!("bad bound in '{line}'"))?;
                    (element, BOUNDED_SEQUENCE, n)
                } else {
                    let n = bound.parse().map_err(|_| format!("bad size in '{line}'"))?;
                    (element, ARRAY, n)
                }
            }
        };
        let (type_id, string_capacity, nested) = if let Some(n) = element.strip_prefix("string<=") {
            let n = n.parse().map_err(|_| format!("bad bound in '{line}'"))?;
            (BOUNDED_STRING, n, String::new())
        } else if let Some(id) = primitive_id(element) {
            (id, 0, String::new())
        } else {
            (NESTED, 0, full_name(element, package))
        };
        out.push(Field {
            name,
            type_id: type_id + increment,
            capacity,
            string_capacity,
            nested,
        });
    }
    if out.is_empty() {
        // What the ROS 2 generator gives an empty message.
        out.push(Field {
            name: "structure_needs_at_least_one_member".into(),
            type_id: 3,
            capacity: 0,
            string_capacity: 0,
            nested: String::new(),
        });
    }
    Ok(out)
}

fn description_json(name: &str, fields: &[Field]) -> String {
    let fields: Vec<String> = fields
        .iter()
        .map(|f| {
            format!(
                "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": \"{}\"}}}}",
                f.name, f.type_id, f.capacity, f.string_capacity, f.nested
            )
        })
        .collect();
    format!(
        "{{\"type_name\": \"{name}\", \"fields\": [{}]}}",
        fields.join(", ")
    )
}

/// The type's hash as ROS 2 spells it: `RIHS01_` and 64 hex digits.
pub fn rihs01(ty: &MsgType) -> Result<String, String> {
    let package = |name: &str| name.split('/').next().unwrap_or("").to_string();
    // Every type the definition can refer to, by full name.
    let mut known: BTreeMap<String, (&str, String)> = BTreeMap::new();
    for (name, def) in ty.dependencies() {
        known.insert(full_name(name, &package(name)), (def, package(name)));
    }
    let own = fields(ty.definition(), &package(ty.name))?;
    // The types reached from the message, sorted by name.
    let mut referenced: BTreeMap<String, String> = BTreeMap::new();
    let mut pending: Vec<String> = own.iter().map(|f| f.nested.clone()).collect();
    while let Some(name) = pending.pop() {
        if name.is_empty() || referenced.contains_key(&name) || name == ty.name {
            continue;
        }
        let (def, pkg) = known
            .get(&name)
            .ok_or_else(|| format!("{}: no definition of {name}", ty.name))?;
        let fs = fields(def, pkg)?;
        pending.extend(fs.iter().map(|f| f.nested.clone()));
        referenced.insert(name.clone(), description_json(&name, &fs));
    }
    let json = format!(
        "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
        description_json(ty.name, &own),
        referenced.into_values().collect::<Vec<_>>().join(", ")
    );
    let digest = Sha256::digest(json.as_bytes());
    let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
    Ok(format!("RIHS01_{hex}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn std_msgs_string_has_the_hash_ros_2_gives_it() {
        // The hash every ROS 2 (Iron and later) install gives std_msgs/msg/String, as it
        // appears in rmw_zenoh's key expressions for `/chatter`.
        let ty = MsgType::new("std_msgs/msg/String", "string data\n", &[]);
        assert_eq!(
            rihs01(&ty).unwrap(),
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
    }

    #[test]
    fn constants_and_defaults_do_not_change_the_hash() {
        let a = MsgType::new("p/msg/A", "float64 x\nuint8 B=2\n", &[]);
        let b = MsgType::new("p/msg/A", "float64 x 0\n", &[]);
        assert_eq!(rihs01(&a).unwrap(), rihs01(&b).unwrap());
        let c = MsgType::new("p/msg/A", "float32 x\n", &[]);
        assert_ne!(rihs01(&a).unwrap(), rihs01(&c).unwrap());
    }

    #[test]
    fn a_missing_dependency_is_an_error() {
        let a = MsgType::new("p/msg/A", "q/B b\n", &[]);
        assert!(rihs01(&a).unwrap_err().contains("q/msg/B"));
    }
}
