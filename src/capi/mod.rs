//! The C ABI: `extern "C"` functions prefixed `mw_`, opaque handles, a status code per call and
//! a thread-local error text, declared for C and C++ by the hand-written `include/microwalk.h`
//! (`tests/capi_c.rs` checks the two against each other). Built into `libmicrowalk.a` and
//! `libmicrowalk.so`; `docs/c-api.md` is the guide.
//!
//! Every function body runs under `guard`: arguments are checked (null pointers, counts,
//! alignment, NaN data, indices) before anything is read, errors become a status code and text,
//! and a panic (a microwalk bug) is caught and reported as [`MwStatus::Panic`] instead of
//! unwinding into C. Handles are boxes: a handle pointer is checked for null, but a dangling or
//! foreign one cannot be detected (as with any C library).

mod displacement;
mod mesh;
mod shading;

pub use displacement::*;
pub use mesh::*;
pub use shading::*;

use std::cell::RefCell;
use std::ffi::{CString, c_char, c_int};

use crate::error::Error;
use crate::panic::catch;

/// `mw_status`: the result of every C function that can fail. `MW_OK` is 0.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MwStatus {
    /// `MW_OK`
    Ok = 0,
    /// `MW_ERROR_NULL_POINTER`: a required pointer argument is NULL.
    NullPointer = 1,
    /// `MW_ERROR_INVALID_ARGUMENT`: an argument is out of its range, a count overflows, a
    /// handle was not made by microwalk, ...
    InvalidArgument = 2,
    /// `MW_ERROR_NON_FINITE`: a coordinate or parameter is NaN or infinite.
    NonFinite = 3,
    /// `MW_ERROR_INDEX_OUT_OF_RANGE`: a vertex, triangle or microtriangle index is too large.
    IndexOutOfRange = 4,
    /// `MW_ERROR_EMPTY_MESH`: no vertices or no triangles.
    EmptyMesh = 5,
    /// `MW_ERROR_ZERO_AREA_TRIANGLE`
    ZeroAreaTriangle = 6,
    /// `MW_ERROR_ZERO_NORMAL`: a vertex normal of (near) zero length.
    ZeroNormal = 7,
    /// `MW_ERROR_SHELL_FOLDS`: no longer returned (folding shells are traced by the general
    /// route); kept so that the other codes keep their values.
    ShellFolds = 8,
    /// `MW_ERROR_RESOLUTION`: the grid resolution N is out of range.
    Resolution = 9,
    /// `MW_ERROR_INVALID_BOUNDS`: displacement bounds that are not finite or have min > max.
    InvalidBounds = 10,
    /// `MW_ERROR_HEIGHT_MAP`: a height map that cannot be read or used.
    HeightMap = 11,
    /// `MW_ERROR_EMBREE`: Embree reported an error.
    Embree = 12,
    /// `MW_ERROR_PANIC`: an internal error (a bug in microwalk), caught before reaching C.
    Panic = 13,
}

impl MwStatus {
    /// Every status, in code order.
    pub const ALL: [MwStatus; 14] = [
        MwStatus::Ok,
        MwStatus::NullPointer,
        MwStatus::InvalidArgument,
        MwStatus::NonFinite,
        MwStatus::IndexOutOfRange,
        MwStatus::EmptyMesh,
        MwStatus::ZeroAreaTriangle,
        MwStatus::ZeroNormal,
        MwStatus::ShellFolds,
        MwStatus::Resolution,
        MwStatus::InvalidBounds,
        MwStatus::HeightMap,
        MwStatus::Embree,
        MwStatus::Panic,
    ];

    /// The C name of the code, e.g. `MW_ERROR_NULL_POINTER`.
    pub fn name(self) -> &'static std::ffi::CStr {
        match self {
            MwStatus::Ok => c"MW_OK",
            MwStatus::NullPointer => c"MW_ERROR_NULL_POINTER",
            MwStatus::InvalidArgument => c"MW_ERROR_INVALID_ARGUMENT",
            MwStatus::NonFinite => c"MW_ERROR_NON_FINITE",
            MwStatus::IndexOutOfRange => c"MW_ERROR_INDEX_OUT_OF_RANGE",
            MwStatus::EmptyMesh => c"MW_ERROR_EMPTY_MESH",
            MwStatus::ZeroAreaTriangle => c"MW_ERROR_ZERO_AREA_TRIANGLE",
            MwStatus::ZeroNormal => c"MW_ERROR_ZERO_NORMAL",
            MwStatus::ShellFolds => c"MW_ERROR_SHELL_FOLDS",
            MwStatus::Resolution => c"MW_ERROR_RESOLUTION",
            MwStatus::InvalidBounds => c"MW_ERROR_INVALID_BOUNDS",
            MwStatus::HeightMap => c"MW_ERROR_HEIGHT_MAP",
            MwStatus::Embree => c"MW_ERROR_EMBREE",
            MwStatus::Panic => c"MW_ERROR_PANIC",
        }
    }
}

/// A failed call: its status and the text `mw_last_error` will return.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Failure {
    status: MwStatus,
    text: String,
}

impl Failure {
    pub(crate) fn new(status: MwStatus, text: impl Into<String>) -> Failure {
        Failure {
            status,
            text: text.into(),
        }
    }

    /// `MW_ERROR_NULL_POINTER` for the argument `name`.
    pub(crate) fn null(name: &str) -> Failure {
        Failure::new(MwStatus::NullPointer, format!("{name} is NULL"))
    }

    pub(crate) fn invalid(text: impl Into<String>) -> Failure {
        Failure::new(MwStatus::InvalidArgument, text)
    }
}

impl From<Error> for Failure {
    fn from(e: Error) -> Failure {
        let status = match &e {
            Error::Embree { .. } => MwStatus::Embree,
            Error::EmptyMesh(_) => MwStatus::EmptyMesh,
            Error::LengthMismatch { .. } => MwStatus::InvalidArgument,
            Error::NonFinite { .. } => MwStatus::NonFinite,
            Error::IndexOutOfRange { .. } => MwStatus::IndexOutOfRange,
            Error::ZeroAreaTriangle { .. } => MwStatus::ZeroAreaTriangle,
            Error::ZeroNormal { .. } => MwStatus::ZeroNormal,
            Error::ShellFolds { .. } => MwStatus::ShellFolds,
            Error::Resolution { .. } => MwStatus::Resolution,
            Error::InvalidBounds { .. } => MwStatus::InvalidBounds,
            Error::HeightMap { .. } => MwStatus::HeightMap,
            Error::MeshFile { .. } => MwStatus::InvalidArgument,
            Error::TooLarge { .. } => MwStatus::InvalidArgument,
            Error::CallbackPanic(_) => MwStatus::Panic,
            Error::InvalidArgument(_) => MwStatus::InvalidArgument,
        };
        Failure::new(status, e.to_string())
    }
}

thread_local! {
    /// The error text of the last `mw_` call on this thread (empty after a success).
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_last_error(text: &str) {
    // A NUL inside the text would cut it short in C: replace it.
    let c = CString::new(text.replace('\0', "\u{FFFD}")).unwrap_or_default();
    let _ = LAST_ERROR.try_with(|e| {
        if let Ok(mut e) = e.try_borrow_mut() {
            *e = c;
        }
    });
}

/// Runs the body of the C function `name`: sets the thread's error text from its result
/// (prefixed with `name`; empty on success) and returns its status. A panic is caught and
/// becomes [`MwStatus::Panic`]; nothing unwinds out of this function.
pub(crate) fn guard(name: &str, body: impl FnOnce() -> Result<(), Failure>) -> MwStatus {
    let result = catch(body);
    // Reporting must not unwind either: a panic while formatting is swallowed.
    let reported = catch(|| match result {
        Ok(Ok(())) => {
            set_last_error("");
            MwStatus::Ok
        }
        Ok(Err(failure)) => {
            set_last_error(&format!("{name}: {}", failure.text));
            failure.status
        }
        Err(text) => {
            set_last_error(&internal_error(name, &text));
            MwStatus::Panic
        }
    });
    reported.unwrap_or(MwStatus::Panic)
}

/// Runs the body of a C function that returns nothing (the `_free` functions). They leave the
/// thread's error text as it is, so that they can be called while handling another call's
/// error; only a panic (a microwalk bug, which they cannot return) is caught and recorded.
pub(crate) fn guard_void(name: &str, body: impl FnOnce()) {
    if let Err(text) = catch(body) {
        let _ = catch(|| set_last_error(&internal_error(name, &text)));
    }
}

/// The error text of the C function `name` when it panicked with `text`.
fn internal_error(name: &str, text: &str) -> String {
    format!("{name}: internal error (a panic in microwalk, please report it): {text}")
}

/// `const char *mw_last_error(void)`: the error text of the last `mw_` call on this thread,
/// or `""` if it succeeded. Never NULL; valid until the next `mw_` call on this thread.
#[unsafe(no_mangle)]
pub extern "C" fn mw_last_error() -> *const c_char {
    catch(|| {
        LAST_ERROR
            .try_with(|e| e.try_borrow().map(|e| e.as_ptr()).ok())
            .ok()
            .flatten()
    })
    .ok()
    .flatten()
    .unwrap_or(c"".as_ptr())
}

/// `const char *mw_status_name(mw_status status)`: the C name of a status code, e.g.
/// `"MW_ERROR_NULL_POINTER"`, or `"MW_STATUS_UNKNOWN"` for a value that is none. A static
/// string. Takes the raw integer: C may pass any value of the enum's type.
#[unsafe(no_mangle)]
pub extern "C" fn mw_status_name(status: c_int) -> *const c_char {
    usize::try_from(status)
        .ok()
        .and_then(|i| MwStatus::ALL.get(i))
        .map_or(c"MW_STATUS_UNKNOWN", |s| s.name())
        .as_ptr()
}

// ---------------------------------------------------------------------------------------------
// Argument checks shared by the functions
// ---------------------------------------------------------------------------------------------

/// The caller's output `out` (the argument `name`), set to `empty` so that it holds `empty`
/// after any failure.
///
/// # Safety
/// `out` is NULL or points to writable storage for a `T` (the header's contract).
pub(crate) unsafe fn out_value<'a, T>(
    out: *mut T,
    name: &str,
    empty: T,
) -> Result<&'a mut T, Failure> {
    if out.is_null() {
        return Err(Failure::null(name));
    }
    if !out.is_aligned() {
        return Err(Failure::invalid(format!("{name} is not aligned")));
    }
    // SAFETY: non-null and aligned; writable per the function's contract.
    let slot = unsafe { &mut *out };
    *slot = empty;
    Ok(slot)
}

/// The output slot `out` of a constructor, set to NULL so that it is NULL after any failure.
///
/// # Safety
/// `out` is NULL or points to writable storage for a `*mut T` (the header's contract).
pub(crate) unsafe fn out_slot<'a, T>(
    out: *mut *mut T,
    name: &str,
) -> Result<&'a mut *mut T, Failure> {
    // SAFETY: the function's contract.
    unsafe { out_value(out, name, std::ptr::null_mut()) }
}

/// A caller's array of `count` items of `T` at `ptr`, checked for NULL, size and alignment.
///
/// # Safety
/// A non-null `ptr` points to at least `count` readable items of `T` that stay unchanged
/// during the call (the header's contract).
pub(crate) unsafe fn array<'a, T>(
    ptr: *const T,
    count: usize,
    name: &str,
) -> Result<&'a [T], Failure> {
    if ptr.is_null() {
        return Err(Failure::null(name));
    }
    if !ptr.is_aligned() {
        return Err(Failure::invalid(format!(
            "{name} is not aligned to {} bytes",
            std::mem::align_of::<T>()
        )));
    }
    let fits = count
        .checked_mul(std::mem::size_of::<T>())
        .is_some_and(|bytes| bytes <= isize::MAX as usize);
    if !fits {
        return Err(Failure::invalid(format!(
            "{name} would hold {count} items, more than memory can"
        )));
    }
    // SAFETY: non-null, aligned, at most isize::MAX bytes; readable per the contract.
    Ok(unsafe { std::slice::from_raw_parts(ptr, count) })
}

/// `Ok` if `value` is finite, else `MW_ERROR_NON_FINITE` naming it.
pub(crate) fn finite(name: &str, value: f32) -> Result<(), Failure> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Failure::new(
            MwStatus::NonFinite,
            format!("{name} is not finite: {value}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn last_error() -> String {
        // SAFETY: never NULL, NUL-terminated.
        unsafe { std::ffi::CStr::from_ptr(mw_last_error()) }
            .to_string_lossy()
            .into_owned()
    }

    #[test]
    fn a_panic_becomes_a_status_and_text_not_an_unwind() {
        let status = guard("mw_test", || panic!("boom"));
        assert_eq!(status, MwStatus::Panic);
        let text = last_error();
        assert!(text.starts_with("mw_test: internal error"), "{text}");
        assert!(text.ends_with("boom"), "{text}");
        guard_void("mw_test_void", || panic!("again"));
        assert!(last_error().starts_with("mw_test_void: internal error"));
        assert!(last_error().ends_with("again"));
        assert_eq!(guard("mw_test", || Ok(())), MwStatus::Ok);
        assert_eq!(last_error(), "");
    }

    #[test]
    fn void_functions_leave_the_error_text_alone_unless_they_panic() {
        let _ = guard("mw_test", || Err(Failure::invalid("kept")));
        guard_void("mw_test_void", || ());
        assert_eq!(last_error(), "mw_test: kept");
    }

    #[test]
    fn error_text_keeps_interior_nuls_visible() {
        let status = guard("mw_test", || Err(Failure::invalid("a\0b")));
        assert_eq!(status, MwStatus::InvalidArgument);
        assert_eq!(last_error(), "mw_test: a\u{FFFD}b");
    }
}
