//! The provenance every table (and sidecar file) carries in its `rinspipe` key-value entry:
//! built here, once, so each stage states the same header — schema version, producer, its
//! version, the stage — and the table's units from its definition, then adds what it alone
//! knows. Keys serialise sorted (serde_json's map), so equal provenance gives equal bytes.

use serde::Serialize;
use serde_json::{Map, Value};

use crate::schema::tables::{TableDef, TABLE_SCHEMA_VERSION};

/// Provenance under construction.
#[derive(Debug, Clone)]
pub struct Provenance(Map<String, Value>);

impl Provenance {
    /// The common header of stage `stage` (`ingest`, `replay`, `report`).
    pub fn new(stage: &str) -> Self {
        let mut m = Map::new();
        m.insert("schema_version".into(), TABLE_SCHEMA_VERSION.into());
        m.insert("producer".into(), "rinspipe".into());
        m.insert("producer_version".into(), env!("CARGO_PKG_VERSION").into());
        m.insert("stage".into(), stage.into());
        Provenance(m)
    }

    /// Sets `key` (replacing an earlier value). A value that does not serialise is recorded
    /// as null rather than dropped silently from a table that is otherwise complete.
    pub fn with(mut self, key: &str, value: impl Serialize) -> Self {
        self.0.insert(key.into(), serde_json::to_value(value).unwrap_or(Value::Null));
        self
    }

    /// Adds every key of a JSON object (a stage's own block); other values are ignored.
    pub fn extend(mut self, extra: Value) -> Self {
        if let Value::Object(e) = extra {
            self.0.extend(e);
        }
        self
    }

    /// The table's name and the units of its columns, from its definition.
    pub fn table(self, name: &str, def: &TableDef) -> Self {
        self.with("table", name).with("units", units(def))
    }

    /// The JSON text of the entry.
    pub fn text(&self) -> String {
        Value::Object(self.0.clone()).to_string()
    }

    /// The JSON value (for files that embed it).
    pub fn value(&self) -> Value {
        Value::Object(self.0.clone())
    }
}

/// Column → unit of a table definition (columns without a unit left out).
pub fn units(def: &TableDef) -> Map<String, Value> {
    def.columns.iter().filter(|c| !c.unit.is_empty()).map(|c| (c.name.to_string(), Value::from(c.unit))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::tables::NAV_TABLE;

    #[test]
    fn the_header_and_units_come_from_one_place_and_keys_are_sorted() {
        let p = Provenance::new("replay").table("nav", &NAV_TABLE).with("mode", "joint");
        let v: Value = serde_json::from_str(&p.text()).unwrap();
        assert_eq!(v["producer"], "rinspipe");
        assert_eq!(v["schema_version"], TABLE_SCHEMA_VERSION);
        assert_eq!(v["stage"], "replay");
        assert_eq!(v["units"]["lat_deg"], "deg");
        let again = Provenance::new("replay").with("mode", "joint").table("nav", &NAV_TABLE);
        assert_eq!(p.text(), again.text(), "insertion order does not change the bytes");
        let other = p.clone().with("table", "handovers");
        assert_ne!(other.text(), p.text());
    }
}
