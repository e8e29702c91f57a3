//! Minimal writer for NumPy `.npy` files (format 1.0, little endian, C order): how the Python
//! trainer reads tables the Rust side computes.

use std::io::Write;

/// Element types written here.
pub trait NpyElement: Copy {
    const DESCR: &'static str;
    fn write_le(self, out: &mut Vec<u8>);
}

impl NpyElement for f32 {
    const DESCR: &'static str = "<f4";
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

impl NpyElement for i32 {
    const DESCR: &'static str = "<i4";
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// Writes `data` (row-major, `shape.iter().product()` elements) as an `.npy` file.
///
/// ```
/// let mut buf = Vec::new();
/// mrta_core::map::npy::write_npy(&mut buf, &[2, 2], &[1i32, 2, 3, 4]).unwrap();
/// assert_eq!(&buf[..6], b"\x93NUMPY");
/// assert_eq!(buf.len() % 16, 0);
/// ```
pub fn write_npy<T: NpyElement>(out: &mut impl Write, shape: &[usize], data: &[T]) -> std::io::Result<()> {
    assert_eq!(shape.iter().product::<usize>(), data.len(), "shape does not match the data");
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", T::DESCR);
    // Magic (6) + version (2) + header length (2) + header, padded with spaces to a multiple of
    // 64 and ended by a newline.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat(total.next_multiple_of(64) - total));
    header.push('\n');
    out.write_all(b"\x93NUMPY\x01\x00")?;
    out.write_all(&(header.len() as u16).to_le_bytes())?;
    out.write_all(header.as_bytes())?;
    let mut bytes = Vec::with_capacity(data.len() * 4);
    for &x in data {
        x.write_le(&mut bytes);
    }
    out.write_all(&bytes)
}
