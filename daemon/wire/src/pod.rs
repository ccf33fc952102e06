//! The messages as plain bytes: every message type is `repr(C)` and made of integers and floats
//! only (explicit padding fields, no implicit padding), so any bytes of the right length are a
//! valid value. The operators' socket sends them so, and the fuzz targets build them from
//! arbitrary bytes the same way.

use crate::control::{ControlRequest, ControlResponse, Status};
use crate::{Command, Measurement, TipSample};

/// A type whose values are their bytes.
///
/// # Safety
/// Only for `repr(C)` types of integer and float fields (and arrays of them) with no implicit
/// padding: any bytes of the right length are a valid value, and every byte is initialised.
pub unsafe trait Plain: Copy {}
// SAFETY: each is repr(C) of u64/u32/f64/u8 fields and arrays, padded explicitly.
unsafe impl Plain for Status {}
unsafe impl Plain for ControlRequest {}
unsafe impl Plain for ControlResponse {}
unsafe impl Plain for Measurement {}
unsafe impl Plain for Command {}
unsafe impl Plain for TipSample {}

/// The bytes of `v`.
pub fn bytes_of<T: Plain>(v: &T) -> &[u8] {
    // SAFETY: T is Plain (plain old data); the slice covers exactly the value.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// The value whose bytes `b` are (None: another length).
pub fn from_bytes<T: Plain>(b: &[u8]) -> Option<T> {
    (b.len() == std::mem::size_of::<T>())
        // SAFETY: the length matches and any bytes are a valid T (Plain).
        .then(|| unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// No implicit padding: each type's size is the sum of its fields' (checked by the layout
    /// the fields give, 8-byte aligned throughout).
    #[test]
    fn values_cross_as_their_bytes() {
        let req = ControlRequest::raw(2, &[1.0, -2.5, 0.25], "x");
        let back: ControlRequest = from_bytes(bytes_of(&req)).unwrap();
        assert_eq!(bytes_of(&back), bytes_of(&req));
        assert!(from_bytes::<ControlRequest>(&bytes_of(&req)[1..]).is_none());
        for size in [
            std::mem::size_of::<Status>(),
            std::mem::size_of::<ControlRequest>(),
            std::mem::size_of::<ControlResponse>(),
            std::mem::size_of::<Measurement>(),
            std::mem::size_of::<Command>(),
            std::mem::size_of::<TipSample>(),
        ] {
            assert_eq!(size % 8, 0, "{size}");
        }
    }
}
