//! Typed reads of single cells of Waymo v2 parquet columns, tolerant of the type variants real
//! files hold (DESIGN.md §9): integers of any width, `f32` or `f64` floats, transforms as
//! fixed-size or variable lists of either float type, enum values as integers or as their names,
//! strings and binaries in any offset width or as views, dictionary-encoded values. Every error
//! says the column, the row and the type found, and what was expected.

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type, UInt16Type,
    UInt32Type, UInt64Type,
};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;

/// One column of a record batch, by its full (dotted) name.
pub(crate) struct Column<'a> {
    pub name: &'a str,
    array: &'a dyn Array,
}

impl<'a> Column<'a> {
    /// The column `name` of `batch`; `None` when the batch does not hold it.
    pub fn find(batch: &'a RecordBatch, name: &'a str) -> Option<Self> {
        batch.column_by_name(name).map(|array| Column {
            name,
            array: array.as_ref(),
        })
    }

    /// The column `name`, or an error saying it is missing.
    pub fn get(batch: &'a RecordBatch, name: &'a str) -> Result<Self, String> {
        Self::find(batch, name).ok_or_else(|| format!("column `{name}` is missing"))
    }

    pub fn is_null(&self, row: usize) -> bool {
        self.array.is_null(row)
    }

    fn error(&self, row: usize, expected: &str) -> String {
        if self.array.is_null(row) {
            format!(
                "column `{}` row {row}: null (expected {expected})",
                self.name
            )
        } else {
            format!(
                "column `{}` row {row}: type {} (expected {expected})",
                self.name,
                self.array.data_type()
            )
        }
    }

    /// An integer of any width.
    pub fn int(&self, row: usize) -> Result<i64, String> {
        non_null(self.array, row)
            .and_then(|a| int_value(a, row))
            .ok_or_else(|| self.error(row, "an integer"))
    }

    /// A float of either width (or an integer).
    pub fn float(&self, row: usize) -> Result<f64, String> {
        non_null(self.array, row)
            .and_then(|a| float_value(a, row))
            .ok_or_else(|| self.error(row, "a number"))
    }

    /// A string.
    pub fn string(&self, row: usize) -> Result<String, String> {
        non_null(self.array, row)
            .and_then(|a| string_value(a, row))
            .ok_or_else(|| self.error(row, "a string"))
    }

    /// An enum value: its integer, or its name looked up with `from_name`.
    pub fn enum_value(
        &self,
        row: usize,
        from_name: impl Fn(&str) -> Option<i64>,
    ) -> Result<i64, String> {
        let array = non_null(self.array, row);
        if let Some(value) = array.and_then(|a| int_value(a, row)) {
            return Ok(value);
        }
        if let Some(name) = array.and_then(|a| string_value(a, row)) {
            return from_name(&name)
                .ok_or_else(|| format!("column `{}` row {row}: unknown name {name:?}", self.name));
        }
        Err(self.error(row, "an enum value (integer or name)"))
    }

    /// Binary bytes (an image).
    pub fn binary(&self, row: usize) -> Result<&'a [u8], String> {
        non_null(self.array, row)
            .and_then(|a| binary_value(a, row))
            .ok_or_else(|| self.error(row, "binary data"))
    }

    /// A list of floats of either width, as f64.
    pub fn floats(&self, row: usize) -> Result<Vec<f64>, String> {
        let values = self.list(row, "a list of numbers")?;
        if let Some(v) = values.as_primitive_opt::<Float64Type>() {
            Ok(v.values().to_vec())
        } else if let Some(v) = values.as_primitive_opt::<Float32Type>() {
            Ok(v.values().iter().map(|&x| x as f64).collect())
        } else {
            Err(format!(
                "column `{}` row {row}: list of {} (expected a list of f32 or f64)",
                self.name,
                values.data_type()
            ))
        }
    }

    /// A list of floats of either width, as f32 (range image values).
    pub fn floats_f32(&self, row: usize) -> Result<Vec<f32>, String> {
        let values = self.list(row, "a list of numbers")?;
        if let Some(v) = values.as_primitive_opt::<Float32Type>() {
            Ok(v.values().to_vec())
        } else if let Some(v) = values.as_primitive_opt::<Float64Type>() {
            Ok(v.values().iter().map(|&x| x as f32).collect())
        } else {
            Err(format!(
                "column `{}` row {row}: list of {} (expected a list of f32 or f64)",
                self.name,
                values.data_type()
            ))
        }
    }

    /// A list of integers of any width (a shape).
    pub fn ints(&self, row: usize) -> Result<Vec<i64>, String> {
        let values = self.list(row, "a list of integers")?;
        (0..values.len())
            .map(|i| int_value(values.as_ref(), i))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| {
                format!(
                    "column `{}` row {row}: list of {} (expected a list of integers)",
                    self.name,
                    values.data_type()
                )
            })
    }

    fn list(&self, row: usize, expected: &str) -> Result<ArrayRef, String> {
        non_null(self.array, row)
            .and_then(|a| list_value(a, row))
            .ok_or_else(|| self.error(row, expected))
    }
}

fn non_null(array: &dyn Array, row: usize) -> Option<&dyn Array> {
    (row < array.len() && !array.is_null(row)).then_some(array)
}

/// The row of a dictionary's values that `row` points at.
fn dictionary_row(array: &dyn Array, row: usize) -> Option<(&dyn Array, usize)> {
    let dictionary = array.as_any_dictionary_opt()?;
    let key = int_value(dictionary.keys(), row)?;
    let key = usize::try_from(key).ok()?;
    let values = dictionary.values().as_ref();
    (key < values.len()).then_some((values, key))
}

fn int_value(array: &dyn Array, row: usize) -> Option<i64> {
    Some(match array.data_type() {
        DataType::Int8 => array.as_primitive_opt::<Int8Type>()?.value(row) as i64,
        DataType::Int16 => array.as_primitive_opt::<Int16Type>()?.value(row) as i64,
        DataType::Int32 => array.as_primitive_opt::<Int32Type>()?.value(row) as i64,
        DataType::Int64 => array.as_primitive_opt::<Int64Type>()?.value(row),
        DataType::UInt8 => array.as_primitive_opt::<UInt8Type>()?.value(row) as i64,
        DataType::UInt16 => array.as_primitive_opt::<UInt16Type>()?.value(row) as i64,
        DataType::UInt32 => array.as_primitive_opt::<UInt32Type>()?.value(row) as i64,
        DataType::UInt64 => {
            i64::try_from(array.as_primitive_opt::<UInt64Type>()?.value(row)).ok()?
        }
        DataType::Dictionary(_, _) => {
            let (values, row) = dictionary_row(array, row)?;
            return int_value(values, row);
        }
        _ => return None,
    })
}

fn float_value(array: &dyn Array, row: usize) -> Option<f64> {
    match array.data_type() {
        DataType::Float64 => Some(array.as_primitive_opt::<Float64Type>()?.value(row)),
        DataType::Float32 => Some(array.as_primitive_opt::<Float32Type>()?.value(row) as f64),
        _ => int_value(array, row).map(|v| v as f64),
    }
}

fn string_value(array: &dyn Array, row: usize) -> Option<String> {
    match array.data_type() {
        DataType::Utf8 => Some(array.as_string_opt::<i32>()?.value(row).to_string()),
        DataType::LargeUtf8 => Some(array.as_string_opt::<i64>()?.value(row).to_string()),
        DataType::Utf8View => Some(array.as_string_view_opt()?.value(row).to_string()),
        DataType::Dictionary(_, _) => {
            let (values, row) = dictionary_row(array, row)?;
            string_value(values, row)
        }
        _ => None,
    }
}

fn binary_value(array: &dyn Array, row: usize) -> Option<&[u8]> {
    match array.data_type() {
        DataType::Binary => Some(array.as_binary_opt::<i32>()?.value(row)),
        DataType::LargeBinary => Some(array.as_binary_opt::<i64>()?.value(row)),
        DataType::BinaryView => Some(array.as_binary_view_opt()?.value(row)),
        DataType::FixedSizeBinary(_) => Some(array.as_fixed_size_binary_opt()?.value(row)),
        _ => None,
    }
}

fn list_value(array: &dyn Array, row: usize) -> Option<ArrayRef> {
    match array.data_type() {
        DataType::List(_) => Some(array.as_list_opt::<i32>()?.value(row)),
        DataType::LargeList(_) => Some(array.as_list_opt::<i64>()?.value(row)),
        DataType::FixedSizeList(_, _) => Some(array.as_fixed_size_list_opt()?.value(row)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use arrow_array::builder::{FixedSizeListBuilder, Float32Builder};
    use arrow_array::{Int8Array, StringArray};
    use arrow_schema::{Field, Schema};

    use super::*;

    #[test]
    fn camera_names_read_as_integers_or_strings() {
        let schema = Arc::new(Schema::new(vec![
            Field::new("key.camera_name", DataType::Int8, false),
            Field::new("named", DataType::Utf8, false),
        ]));
        let batch = RecordBatch::try_new(
            schema,
            vec![
                Arc::new(Int8Array::from(vec![1i8, 4])),
                Arc::new(StringArray::from(vec!["FRONT", "SIDE_LEFT"])),
            ],
        )
        .unwrap();
        let lookup = |name: &str| match name {
            "FRONT" => Some(1),
            "SIDE_LEFT" => Some(4),
            _ => None,
        };
        let ints = Column::get(&batch, "key.camera_name").unwrap();
        let names = Column::get(&batch, "named").unwrap();
        for row in 0..2 {
            assert_eq!(
                ints.enum_value(row, lookup).unwrap(),
                names.enum_value(row, lookup).unwrap()
            );
        }
        let error = ints.floats(0).unwrap_err();
        assert!(
            error.contains("key.camera_name") && error.contains("Int8"),
            "{error}"
        );
    }

    #[test]
    fn f32_transforms_read_as_f64() {
        let mut builder = FixedSizeListBuilder::new(Float32Builder::new(), 16);
        for k in 0..16 {
            builder.values().append_value(k as f32 * 0.5);
        }
        builder.append(true);
        let array: ArrayRef = Arc::new(builder.finish());
        let schema = Arc::new(Schema::new(vec![Field::new(
            "t",
            array.data_type().clone(),
            true,
        )]));
        let batch = RecordBatch::try_new(schema, vec![array]).unwrap();
        let values = Column::get(&batch, "t").unwrap().floats(0).unwrap();
        assert_eq!(values.len(), 16);
        assert_eq!(values[3], 1.5);
    }
}
