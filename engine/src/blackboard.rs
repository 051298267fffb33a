//! The blackboard: typed entries in slots resolved at load time, so that a
//! tick reads and writes by index and allocates nothing.

use std::sync::Arc;

use crate::value::{Value, ValueType};

/// Index of a blackboard entry, fixed when the tree is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Slot(pub u32);

/// Named, typed entries shared by the nodes of one tree.
#[derive(Debug, Clone, Default)]
pub struct Blackboard {
    names: Vec<Arc<str>>,
    types: Vec<ValueType>,
    values: Vec<Option<Value>>,
    /// Number of writes so far (the recorder taps writes by comparing this).
    pub writes: u64,
}

impl Blackboard {
    /// Declare an entry (at build time); returns the existing slot when the
    /// name is already declared.
    pub fn declare(&mut self, name: &str, ty: ValueType) -> Slot {
        if let Some(s) = self.slot(name) {
            return s;
        }
        self.names.push(name.into());
        self.types.push(ty);
        self.values.push(None);
        Slot(self.names.len() as u32 - 1)
    }

    pub fn slot(&self, name: &str) -> Option<Slot> {
        self.names.iter().position(|n| &**n == name).map(|i| Slot(i as u32))
    }

    pub fn get(&self, slot: Slot) -> Option<&Value> {
        self.values.get(slot.0 as usize).and_then(Option::as_ref)
    }

    /// Write a value. A value of another type than the declared one is
    /// refused (load-time checks make this unreachable from procedure files;
    /// it guards against a skill writing what it did not declare).
    pub fn set(&mut self, slot: Slot, value: Value) -> Result<(), String> {
        let i = slot.0 as usize;
        match self.types.get(i) {
            Some(ty) if *ty == value.value_type() => {
                self.values[i] = Some(value);
                self.writes += 1;
                Ok(())
            }
            Some(ty) => Err(format!("blackboard entry '{}' holds a {ty}, not a {}", self.names[i], value.value_type())),
            None => Err(format!("no blackboard slot {i}")),
        }
    }

    pub fn clear(&mut self, slot: Slot) {
        if let Some(v) = self.values.get_mut(slot.0 as usize) {
            *v = None;
        }
    }

    pub fn name(&self, slot: Slot) -> &str {
        self.names.get(slot.0 as usize).map(|n| &**n).unwrap_or("?")
    }

    /// All entries with a value, for reports and the recorder.
    pub fn entries(&self) -> impl Iterator<Item = (&str, &Value)> {
        self.names.iter().zip(&self.values).filter_map(|(n, v)| v.as_ref().map(|v| (&**n, v)))
    }
}
