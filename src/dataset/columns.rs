//! A table's record batch built from *named* columns, checked against its definition in
//! `schema::tables`: a writer that puts two columns of one type in the wrong order fails on its
//! first batch (in the tests) instead of writing a table whose columns are swapped. And the one
//! set of array helpers the writers share.

use std::sync::Arc;

use arrow_array::{
    ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray, TimestampMicrosecondArray, UInt32Array,
};
use arrow_schema::SchemaRef;

use crate::schema::tables::TableDef;

/// A column by the name the table definition gives it.
pub type Named = (&'static str, ArrayRef);

/// The batch of table `def` (its schema `schema`, made once by the caller) from `cols`, which
/// must name the definition's columns in its order.
pub fn batch_in(def: &TableDef, schema: &SchemaRef, cols: Vec<Named>) -> Result<RecordBatch, String> {
    let names: Vec<&str> = cols.iter().map(|c| c.0).collect();
    let want: Vec<&str> = def.columns.iter().map(|c| c.name).collect();
    if names != want {
        let at = names.iter().zip(&want).position(|(a, b)| a != b).unwrap_or(names.len().min(want.len()));
        return Err(format!(
            "table {}: column {at} is {:?} where the definition has {:?} ({} columns given, {} defined)",
            def.name,
            names.get(at).copied().unwrap_or("(none)"),
            want.get(at).copied().unwrap_or("(none)"),
            names.len(),
            want.len()
        ));
    }
    RecordBatch::try_new(schema.clone(), cols.into_iter().map(|c| c.1).collect())
        .map_err(|e| format!("table {}: {e}", def.name))
}

/// [`batch_in`] with the definition's schema.
pub fn batch(def: &TableDef, cols: Vec<Named>) -> Result<RecordBatch, String> {
    batch_in(def, &def.arrow_schema(), cols)
}

pub fn f64s(v: impl IntoIterator<Item = f64>) -> ArrayRef {
    Arc::new(Float64Array::from_iter_values(v))
}

/// Non-finite values (NaN: not available) as nulls.
pub fn f64s_or_null(v: impl IntoIterator<Item = f64>) -> ArrayRef {
    Arc::new(v.into_iter().map(|x| x.is_finite().then_some(x)).collect::<Float64Array>())
}

pub fn opt_f64s(v: impl IntoIterator<Item = Option<f64>>) -> ArrayRef {
    Arc::new(v.into_iter().collect::<Float64Array>())
}

/// Non-finite values as nulls too.
pub fn opt_finite(v: impl IntoIterator<Item = Option<f64>>) -> ArrayRef {
    Arc::new(v.into_iter().map(|x| x.filter(|x| x.is_finite())).collect::<Float64Array>())
}

pub fn i64s(v: impl IntoIterator<Item = i64>) -> ArrayRef {
    Arc::new(Int64Array::from_iter_values(v))
}

pub fn opt_i64s(v: impl IntoIterator<Item = Option<i64>>) -> ArrayRef {
    Arc::new(v.into_iter().collect::<Int64Array>())
}

pub fn u32s(v: impl IntoIterator<Item = u32>) -> ArrayRef {
    Arc::new(UInt32Array::from_iter_values(v))
}

pub fn strs<'a>(v: impl IntoIterator<Item = &'a str>) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v))
}

pub fn opt_strs<'a>(v: impl IntoIterator<Item = Option<&'a str>>) -> ArrayRef {
    Arc::new(v.into_iter().collect::<StringArray>())
}

/// The columns of a vector, moved (no copy: the ingest hot path).
pub fn f64_vec(v: Vec<f64>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}

pub fn opt_f64_vec(v: Vec<Option<f64>>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}

pub fn i64_vec(v: Vec<i64>) -> ArrayRef {
    Arc::new(Int64Array::from(v))
}

pub fn opt_i64_vec(v: Vec<Option<i64>>) -> ArrayRef {
    Arc::new(Int64Array::from(v))
}

pub fn u32_vec(v: Vec<u32>) -> ArrayRef {
    Arc::new(UInt32Array::from(v))
}

pub fn utc_us_vec(v: Vec<Option<i64>>) -> ArrayRef {
    Arc::new(TimestampMicrosecondArray::from(v).with_timezone("UTC"))
}

/// UTC microseconds (null where the time scale has no absolute epoch).
pub fn utc_us(v: impl IntoIterator<Item = Option<i64>>) -> ArrayRef {
    Arc::new(v.into_iter().collect::<TimestampMicrosecondArray>().with_timezone("UTC"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::tables::QC_EVENTS_TABLE;

    fn cols(swap: bool) -> Vec<Named> {
        let (t, t_end) = (opt_i64s([Some(1)]), opt_i64s([Some(2)]));
        let (a, b) =
            if swap { (("t_end_ns", t_end.clone()), ("t_ns", t.clone())) } else { (("t_ns", t), ("t_end_ns", t_end)) };
        vec![
            ("stream", strs(["imu_a"])),
            ("kind", strs(["gap"])),
            a,
            b,
            ("count", i64s([1])),
            ("value", opt_f64s([None])),
            ("value_unit", opt_strs([None])),
            ("detail", strs([""])),
        ]
    }

    #[test]
    fn columns_of_one_type_in_the_wrong_order_are_refused() {
        assert_eq!(batch(&QC_EVENTS_TABLE, cols(false)).unwrap().num_rows(), 1);
        let e = batch(&QC_EVENTS_TABLE, cols(true)).unwrap_err();
        assert!(e.contains("column 2 is \"t_end_ns\" where the definition has \"t_ns\""), "{e}");
        let mut short = cols(false);
        short.pop();
        assert!(batch(&QC_EVENTS_TABLE, short).unwrap_err().contains("7 columns given, 8 defined"));
    }
}
