//! Catching panics where they must not unwind: in Embree's callbacks (ours and the oracle's)
//! and at the C ABI. One place runs code under `catch_unwind`, turns a panic's payload into
//! its text, and keeps the first panic of a geometry for its owner to take as an error.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Mutex;

use crate::error::Error;

/// Runs `f`; a panic in it becomes `Err` with the panic's text. Nothing unwinds out of this
/// function: a payload that panics when read or dropped gives a text saying so.
pub(crate) fn catch<R>(f: impl FnOnce() -> R) -> Result<R, String> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|payload| {
        // The payload is dropped inside: its drop may panic too.
        catch_unwind(AssertUnwindSafe(move || text(&*payload))).unwrap_or_else(|again| {
            // Dropping this one might panic again: leak it instead.
            std::mem::forget(again);
            "a panic whose payload panicked when dropped".into()
        })
    })
}

/// The text of a panic's payload (`panic!`'s message), or a note that it has none.
fn text(payload: &(dyn Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".into())
}

/// The text of the first panic caught in a geometry's callbacks (later ones are dropped), until
/// its owner takes it.
#[derive(Debug, Default)]
pub(crate) struct FirstPanic(Mutex<Option<String>>);

impl FirstPanic {
    /// Keeps `text` unless a panic is kept already.
    pub(crate) fn record(&self, text: String) {
        let mut slot = self.0.lock().unwrap_or_else(|p| p.into_inner());
        slot.get_or_insert(text);
    }

    /// The kept panic, as [`Error::CallbackPanic`]; the slot is empty afterwards.
    pub(crate) fn take_error(&self) -> Option<Error> {
        let mut slot = self.0.lock().unwrap_or_else(|p| p.into_inner());
        slot.take().map(Error::CallbackPanic)
    }
}

/// Runs `f` (a callback's body); on a panic, records it in `first` and returns `fallback`.
pub(crate) fn guarded<R>(first: &FirstPanic, fallback: R, f: impl FnOnce() -> R) -> R {
    catch(f).unwrap_or_else(|text| {
        first.record(text);
        fallback
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_its_text() {
        assert_eq!(catch(|| 7), Ok(7));
        assert_eq!(catch(|| panic!("boom")), Err::<(), _>("boom".into()));
        let n = 3;
        assert_eq!(catch(|| panic!("at {n}")), Err::<(), _>("at 3".into()));
        let other = catch(|| std::panic::panic_any(42u32));
        assert_eq!(other, Err::<(), _>("non-string panic payload".into()));
    }

    /// A payload whose drop panics.
    struct Bomb;

    impl Drop for Bomb {
        fn drop(&mut self) {
            panic!("dropping the payload");
        }
    }

    #[test]
    fn a_payload_that_panics_when_dropped_does_not_unwind() {
        let r = catch(|| std::panic::panic_any(Bomb));
        assert_eq!(
            r,
            Err::<(), _>("a panic whose payload panicked when dropped".into())
        );
    }

    #[test]
    fn the_first_panic_is_kept_until_taken() {
        let first = FirstPanic::default();
        assert!(first.take_error().is_none());
        assert_eq!(guarded(&first, 0, || 5), 5);
        assert!(first.take_error().is_none());
        assert_eq!(guarded(&first, 0, || panic!("one")), 0);
        assert_eq!(guarded(&first, 1, || panic!("two")), 1);
        let e = first.take_error().map(|e| e.to_string());
        assert_eq!(e.as_deref(), Some("a callback panicked inside Embree: one"));
        assert!(first.take_error().is_none());
    }
}
