//! `Device`: an Embree device with its errors and memory use made visible to Rust.

use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char, c_void};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};

use crate::error::{Error, Result};
use crate::ffi;

thread_local! {
    /// The last message Embree's error callback delivered on this thread. Embree calls the error
    /// callback synchronously, on the thread of the failing API call, so the wrapper that made
    /// the call finds the message here right after it.
    static LAST_MESSAGE: RefCell<Option<(u32, String)>> = const { RefCell::new(None) };
}

/// Bytes Embree has allocated on a device, fed by `rtcSetDeviceMemoryMonitorFunction`.
#[derive(Debug, Default)]
pub struct MemoryCounter {
    current: AtomicI64,
    peak: AtomicI64,
}

impl MemoryCounter {
    /// Bytes Embree holds now.
    pub fn current(&self) -> i64 {
        self.current.load(Ordering::Relaxed)
    }

    /// The most bytes Embree has held at once since the device was made (or [`reset_peak`]).
    ///
    /// [`reset_peak`]: MemoryCounter::reset_peak
    pub fn peak(&self) -> i64 {
        self.peak.load(Ordering::Relaxed)
    }

    /// Sets the peak to the current figure.
    pub fn reset_peak(&self) {
        self.peak.store(self.current(), Ordering::Relaxed);
    }

    fn add(&self, bytes: i64) {
        let now = self.current.fetch_add(bytes, Ordering::Relaxed) + bytes;
        self.peak.fetch_max(now, Ordering::Relaxed);
    }
}

struct DeviceInner {
    raw: ffi::RTCDevice,
    memory: MemoryCounter,
    /// Whether we installed the error and memory callbacks (not on a device from `from_raw`).
    callbacks: bool,
}

/// An Embree device. Cheap to clone (shared ownership); released when the last clone, scene and
/// geometry made from it are gone.
#[derive(Clone)]
pub struct Device {
    inner: Arc<DeviceInner>,
}

// SAFETY: Embree's device API is thread-safe (Embree's documentation: all device functions may
// be called from any thread), and the only Rust state, `MemoryCounter`, is atomics.
unsafe impl Send for DeviceInner {}
// SAFETY: as above; `&DeviceInner` only reads the raw handle and the atomics.
unsafe impl Sync for DeviceInner {}

extern "C" fn on_error(_user: *mut c_void, code: ffi::RTCError, message: *const c_char) {
    // Runs inside Embree: must not unwind. Nothing here can panic except allocation failure,
    // which aborts rather than unwinds.
    let text = if message.is_null() {
        String::new()
    } else {
        // SAFETY: Embree passes a NUL-terminated string valid for the duration of the call.
        unsafe { CStr::from_ptr(message) }
            .to_string_lossy()
            .into_owned()
    };
    let _ = LAST_MESSAGE.try_with(|m| {
        if let Ok(mut m) = m.try_borrow_mut() {
            *m = Some((code, text));
        }
    });
}

extern "C" fn on_memory(user: *mut c_void, bytes: isize, _post: bool) -> bool {
    // SAFETY: `user` is the address of the `MemoryCounter` inside the `Arc<DeviceInner>`; the
    // monitor is unset in `DeviceInner::drop` before the device is released, so the counter
    // outlives every call. Only atomics are touched, which cannot panic.
    let counter = unsafe { &*(user as *const MemoryCounter) };
    counter.add(bytes as i64);
    true
}

/// The C name of an `RTCError` code, e.g. `RTC_ERROR_INVALID_OPERATION`.
pub(crate) fn error_name(code: u32) -> String {
    match code {
        ffi::RTC_ERROR_NONE => "RTC_ERROR_NONE".into(),
        ffi::RTC_ERROR_UNKNOWN => "RTC_ERROR_UNKNOWN".into(),
        ffi::RTC_ERROR_INVALID_ARGUMENT => "RTC_ERROR_INVALID_ARGUMENT".into(),
        ffi::RTC_ERROR_INVALID_OPERATION => "RTC_ERROR_INVALID_OPERATION".into(),
        ffi::RTC_ERROR_OUT_OF_MEMORY => "RTC_ERROR_OUT_OF_MEMORY".into(),
        ffi::RTC_ERROR_UNSUPPORTED_CPU => "RTC_ERROR_UNSUPPORTED_CPU".into(),
        ffi::RTC_ERROR_CANCELLED => "RTC_ERROR_CANCELLED".into(),
        other => format!("RTC_ERROR({other})"),
    }
}

/// Embree's own description of an error code (`rtcGetErrorString`).
fn error_text(code: u32) -> String {
    // SAFETY: `rtcGetErrorString` returns a static string for any code (or null).
    let p = unsafe { ffi::rtcGetErrorString(code) };
    if p.is_null() {
        error_name(code)
    } else {
        // SAFETY: non-null results are static NUL-terminated strings.
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }
}

/// Turns Embree's per-thread error code for `raw` (null: device creation) into a `Result`,
/// picking up the message the error callback left on this thread.
pub(crate) fn check_raw(raw: ffi::RTCDevice) -> Result<()> {
    // SAFETY: `rtcGetDeviceError` accepts any device handle or null, and reads and clears this
    // thread's error code.
    let code = unsafe { ffi::rtcGetDeviceError(raw) };
    let message = LAST_MESSAGE.with(|m| m.borrow_mut().take());
    if code == ffi::RTC_ERROR_NONE {
        return Ok(());
    }
    let name = error_name(code);
    let message = match message {
        Some((c, text)) if c == code && !text.is_empty() => text,
        _ => error_text(code),
    };
    Err(Error::Embree {
        code,
        name,
        message,
    })
}

impl Device {
    /// A device with Embree's default configuration.
    ///
    /// # Errors
    /// [`Error::Embree`] if Embree cannot make a device (e.g. an unsupported CPU).
    pub fn new() -> Result<Device> {
        Device::with_config("")
    }

    /// A device with an Embree configuration string, e.g. `"threads=2,verbose=0"`.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] if `config` holds a NUL byte; [`Error::Embree`] if Embree
    /// rejects the configuration or cannot make a device.
    pub fn with_config(config: &str) -> Result<Device> {
        let config = CString::new(config)
            .map_err(|_| Error::InvalidArgument("device config contains a NUL byte".into()))?;
        // SAFETY: `config` is a valid NUL-terminated string for the duration of the call.
        let raw = unsafe { ffi::rtcNewDevice(config.as_ptr()) };
        if raw.is_null() {
            return Err(check_raw(std::ptr::null_mut())
                .err()
                .unwrap_or(Error::Embree {
                    code: ffi::RTC_ERROR_UNKNOWN,
                    name: error_name(ffi::RTC_ERROR_UNKNOWN),
                    message: "rtcNewDevice returned null without an error code".into(),
                }));
        }
        let inner = Arc::new(DeviceInner {
            raw,
            memory: MemoryCounter::default(),
            callbacks: true,
        });
        let counter = &inner.memory as *const MemoryCounter as *mut c_void;
        // SAFETY: `raw` is a live device; `on_error` and `on_memory` never unwind; `counter`
        // points into the `Arc`, which outlives the device's use of it (see `on_memory`).
        unsafe {
            ffi::rtcSetDeviceErrorFunction(raw, Some(on_error), std::ptr::null_mut());
            ffi::rtcSetDeviceMemoryMonitorFunction(raw, Some(on_memory), counter);
        }
        let device = Device { inner };
        device.check()?;
        Ok(device)
    }

    /// A `Device` for a raw device that someone else made (a renderer with its own bindings):
    /// retains it, releasing that reference when the last clone goes, and installs nothing on
    /// it. The device's error and memory callbacks stay its owner's, so [`memory`](Self::memory)
    /// reads zero and errors carry Embree's text for the code (`rtcGetErrorString`): the
    /// detailed message goes to the owner's error callback, if any. Errors are read with
    /// `rtcGetDeviceError`, which also reads (and clears) an error the owner left unread on
    /// this thread.
    ///
    /// # Safety
    /// `raw` must be null or a live device of the linked Embree library.
    pub unsafe fn from_raw(raw: ffi::RTCDevice) -> Result<Device> {
        if raw.is_null() {
            return Err(Error::InvalidArgument("the RTCDevice is null".into()));
        }
        // SAFETY: `raw` is a live device (the caller's contract); the reference taken here is
        // released in `DeviceInner::drop`.
        unsafe { ffi::rtcRetainDevice(raw) };
        let device = Device {
            inner: Arc::new(DeviceInner {
                raw,
                memory: MemoryCounter::default(),
                callbacks: false,
            }),
        };
        device.check()?;
        Ok(device)
    }

    /// The raw handle, valid while this `Device` (or a clone) lives. Do not release it.
    pub fn as_raw(&self) -> ffi::RTCDevice {
        self.inner.raw
    }

    /// Embree's version as a number, e.g. 40303 for 4.3.3.
    pub fn version(&self) -> u32 {
        // SAFETY: a property query on a live device.
        unsafe {
            ffi::rtcGetDeviceProperty(self.inner.raw, ffi::RTC_DEVICE_PROPERTY_VERSION) as u32
        }
    }

    /// A raw device property (`RTC_DEVICE_PROPERTY_*`).
    pub fn property(&self, property: ffi::RTCDeviceProperty) -> Result<isize> {
        // SAFETY: a property query on a live device; unknown properties set an error code.
        let v = unsafe { ffi::rtcGetDeviceProperty(self.inner.raw, property) };
        self.check()?;
        Ok(v)
    }

    /// Bytes Embree holds for this device, as its memory monitor reports them.
    pub fn memory(&self) -> &MemoryCounter {
        &self.inner.memory
    }

    /// Returns the error Embree recorded on this thread for this device since the last check.
    pub fn check(&self) -> Result<()> {
        check_raw(self.inner.raw)
    }
}

impl Drop for DeviceInner {
    fn drop(&mut self) {
        // SAFETY: the last Rust owner is going; unset the callbacks whose user data is this
        // struct (if we installed them: a device from `from_raw` keeps its owner's), then drop
        // our reference. Scenes and geometries hold `Device` clones, so none of ours is alive.
        // A renderer that retained the raw handle itself keeps a device with no callbacks
        // pointing at freed memory.
        unsafe {
            if self.callbacks {
                ffi::rtcSetDeviceMemoryMonitorFunction(self.raw, None, std::ptr::null_mut());
                ffi::rtcSetDeviceErrorFunction(self.raw, None, std::ptr::null_mut());
            }
            ffi::rtcReleaseDevice(self.raw);
        }
    }
}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device")
            .field("version", &self.version())
            .field("memory", &self.inner.memory.current())
            .finish()
    }
}
