//! The C ABI of the linked Embree, as the C compiler sees it, equals bindgen's Rust structs.

use microwalk::ffi::abi::{c_layout, rust_layout};

#[test]
fn rust_layout_equals_c_layout() {
    let c = c_layout();
    let rust = rust_layout();
    assert!(
        c.len() >= 50,
        "the C probe reported only {} entries",
        c.len()
    );
    for (name, value) in &c {
        let r = rust.iter().find(|(n, _)| n == name).unwrap_or_else(|| {
            panic!("Rust does not check `{name}` (C says {value})");
        });
        assert_eq!(r.1, *value, "`{name}`: Rust {} but C {}", r.1, value);
    }
    assert_eq!(c.len(), rust.len(), "C and Rust check different entries");
}

#[test]
fn ray_hit_is_the_size_of_the_linked_headers() {
    // Debian's Embree 4.3.3 is built with RTC_GEOMETRY_INSTANCE_ARRAY: RTCHit carries
    // instPrimID and RTCRayHit is 96 bytes (80 with the headers bundled in embree4-sys).
    let c = c_layout();
    let size = c.iter().find(|(n, _)| n == "sizeof RTCRayHit").unwrap().1;
    let has_inst_prim = c.iter().any(|(n, _)| n == "offsetof RTCHit.instPrimID");
    assert_eq!(size, if has_inst_prim { 96 } else { 80 });
    assert_eq!(std::mem::size_of::<microwalk::ffi::RTCRayHit>(), size);
}
