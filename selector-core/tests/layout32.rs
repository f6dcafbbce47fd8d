//! Size arithmetic where `usize` is 32 bits, as on the firmware: the layout
//! computed by `Layout::with_limit(.., u32::MAX)` must equal a layout written
//! here in checked u32 arithmetic, line for line from the format, at every
//! size, and be an error exactly where the u32 one overflows. Runs without
//! the `std` feature.

use selector_core::image::layout::Layout;
use selector_core::image::{Header, Kind, FORMAT_MAX_DIM};
use selector_core::Error;

fn header(kind: Kind, d: usize, h: usize, c: usize, normalization: bool) -> Header {
    Header {
        kind,
        input_dim: d,
        hidden_dim: h,
        chunk_len: 100,
        candidates: (1..=c as u16).collect(),
        normalization,
        activation_scales: if kind == Kind::Q8 { [1.0; 4] } else { [0.0; 4] },
        profile: Default::default(),
        provenance: None,
    }
}

/// The image length in u32 with checked operations, from the format's
/// description in `image/layout.rs`; None where a u32 would overflow.
fn image_len_u32(kind: Kind, d: u32, h: u32, c: u32, normalization: bool, header_len: u32) -> Option<u32> {
    let align = |n: u32| n.checked_add(15).map(|m| m / 16 * 16);
    let take =
        |at: u32, elements: u32, size: u32| -> Option<u32> { align(at)?.checked_add(elements.checked_mul(size)?) };
    let q8_len =
        |out: u32, inp: u32| -> Option<u32> { (out.checked_add(3)? / 4 * 4).checked_mul(inp.checked_add(3)? / 4 * 4) };
    let mut at = align(header_len)?;
    if normalization {
        at = take(at, d, 4)?;
        at = take(at, d, 4)?;
    }
    for (l, (out, inp)) in [(h, d), (h, h), (h, h), (c, h)].into_iter().enumerate() {
        match kind {
            Kind::F32 => {
                at = take(at, out.checked_mul(inp)?, 4)?;
                at = take(at, out, 4)?;
            }
            Kind::Q8 => {
                at = take(at, q8_len(out, inp)?, 1)?;
                at = take(at, out, 4)?; // bias
                if l < 3 {
                    at = take(at, out, 4)?; // multiplier
                    at = take(at, out, 4)?; // shift
                } else {
                    at = take(at, out, 4)?; // output scale
                }
                at = take(at, out, 4)?; // weight scale
            }
        }
    }
    at.checked_add(4)
}

fn layout_len_32(kind: Kind, d: usize, h: usize, c: usize, norm: bool, header_len: usize) -> Result<u32, Error> {
    Layout::with_limit(&header(kind, d, h, c, norm), header_len, u32::MAX as u64).map(|l| l.image_len() as u32)
}

#[test]
fn the_32_bit_layout_matches_checked_u32_arithmetic_at_every_size() {
    let dims = [1usize, 3, 7, 100, 1000, 20_000, 32_767, 32_768, 46_340, 46_341, 60_000, 65_535];
    let mut overflowed = 0;
    for kind in [Kind::F32, Kind::Q8] {
        for &d in &dims {
            for &h in &dims {
                for (c, norm, header_len) in [(1, false, 31), (6, true, 40), (16, true, 92)] {
                    let want = image_len_u32(kind, d as u32, h as u32, c as u32, norm, header_len as u32);
                    let got = layout_len_32(kind, d, h, c, norm, header_len as usize);
                    match want {
                        Some(len) => assert_eq!(got, Ok(len), "{kind:?} D {d} H {h} C {c}"),
                        None => {
                            overflowed += 1;
                            assert_eq!(got, Err(Error::SizeOverflow), "{kind:?} D {d} H {h} C {c}");
                        }
                    }
                }
            }
        }
    }
    assert!(overflowed > 0, "the grid must reach sizes that overflow 32 bits");
}

/// At the boundary: the largest H whose f32 image fits 32 bits, and one more.
#[test]
fn the_32_bit_boundary_is_exact() {
    for kind in [Kind::F32, Kind::Q8] {
        let fits = |h: usize| image_len_u32(kind, FORMAT_MAX_DIM, h as u32, 6, true, 40).is_some();
        let (mut lo, mut hi) = (1usize, FORMAT_MAX_DIM as usize);
        assert!(fits(lo) && !fits(hi), "{kind:?}: the boundary lies inside the format's range");
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if fits(mid) {
                lo = mid
            } else {
                hi = mid
            }
        }
        let d = FORMAT_MAX_DIM as usize;
        assert!(layout_len_32(kind, d, lo, 6, true, 40).is_ok(), "{kind:?} H {lo}");
        assert_eq!(layout_len_32(kind, d, hi, 6, true, 40), Err(Error::SizeOverflow), "{kind:?} H {hi}");
        // The same header is fine where usize is 64 bits.
        if usize::BITS == 64 {
            assert!(Layout::new(&header(kind, d, hi, 6, true), 40).is_ok());
        }
    }
}

/// Why it matters: unchecked 32-bit arithmetic wraps the length of a large
/// image to a small number, which a crafted image could then match.
#[test]
fn unchecked_32_bit_arithmetic_would_wrap() {
    let (d, h) = (40_000u32, 46_000u32);
    let wrapped = d.wrapping_mul(h).wrapping_mul(4).wrapping_add(h.wrapping_mul(h).wrapping_mul(8));
    let exact = 4 * d as u64 * h as u64 + 8 * h as u64 * h as u64;
    assert!((wrapped as u64) < exact);
    assert_eq!(layout_len_32(Kind::F32, d as usize, h as usize, 6, false, 40), Err(Error::SizeOverflow));
}
