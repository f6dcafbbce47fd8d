//! Validating decoder: `&[u8] -> DecodedImage`, checking everything before any
//! weight is used.

use super::layout::{q8_index, q8_row_len, q8_stored_byte, Layout, Span, Q8_QUAD};
use super::{
    Header, HeaderBody, HeaderBodyV2, HeaderBodyV3, Preamble, Provenance, CRC, CRC_LEN, FORMAT_VERSION,
    FORMAT_VERSION_PAPER, FORMAT_VERSION_PROFILE, MAGIC, MAX_HEADER_LEN,
};
use crate::error::{Error, Section};
use crate::quant;

/// A checked image: its header, layout and the borrowed bytes.
#[derive(Debug, Clone)]
pub struct DecodedImage<'a> {
    /// The validated header.
    pub header: Header,
    /// Where each array is.
    pub layout: Layout,
    /// The whole image, CRC included.
    pub bytes: &'a [u8],
}

impl<'a> DecodedImage<'a> {
    /// An f32 array, read in place.
    pub fn f32s(&self, span: Span) -> &'a [f32] {
        // Alignment and length were checked by `decode`; an empty slice is the
        // safe answer should that ever not hold.
        bytemuck::try_cast_slice(&self.bytes[span.start..span.end()]).unwrap_or(&[])
    }

    /// An i32 array, read in place.
    pub fn i32s(&self, span: Span) -> &'a [i32] {
        bytemuck::try_cast_slice(&self.bytes[span.start..span.end()]).unwrap_or(&[])
    }

    /// The raw bytes of a span.
    fn bytes_of(&self, span: Span) -> &'a [u8] {
        &self.bytes[span.start..span.end()]
    }

    /// An i8 array, read in place.
    pub fn i8s(&self, span: Span) -> &'a [i8] {
        bytemuck::cast_slice(&self.bytes[span.start..span.end()])
    }
}

/// Decodes and validates an image for a build whose scratch buffers hold at
/// most `max_input` features and `max_hidden` hidden units.
///
/// Checks, in order: length, alignment, magic, version, header encoding (it
/// must be the canonical one: re-encoding the decoded header gives the same
/// bytes), kind, dimensions, candidate list, sizes (no length overflows this
/// target's `usize`), total length, CRC, padding, then every value (finite
/// weights, positive scales, valid requantisation parameters, zero q8 padding
/// weights). So an image has exactly one valid encoding.
///
/// ```
/// # #[cfg(feature = "std")] {
/// use selector_core::encode::{encode_f32, DenseParams, SelectorParams};
/// use selector_core::{image, Error, Kind};
///
/// let dense = |out_dim: usize, in_dim: usize| DenseParams {
///     out_dim,
///     in_dim,
///     weight: vec![0.5; out_dim * in_dim],
///     bias: vec![0.0; out_dim],
/// };
/// let params = SelectorParams {
///     chunk_len: 100,
///     candidates: vec![1, 50, 100],
///     normalization: None,
///     layers: [dense(8, 4), dense(8, 8), dense(8, 8), dense(3, 8)],
///     profile: Default::default(),
///     provenance: None,
/// };
/// let mut img = encode_f32(&params).unwrap();
/// let decoded = image::decode(img.as_bytes(), 64, 32).unwrap();
/// assert_eq!(decoded.header.kind, Kind::F32);
/// assert_eq!((decoded.header.input_dim, decoded.header.hidden_dim), (4, 8));
/// assert_eq!(decoded.layout.image_len(), img.as_bytes().len());
///
/// // Too big for these limits, or corrupted: an error, never a panic.
/// assert!(matches!(image::decode(img.as_bytes(), 2, 32), Err(Error::DimensionOutOfRange { .. })));
/// let last = img.as_bytes().len() - 1;
/// img.as_bytes_mut()[last] ^= 1;
/// assert!(matches!(image::decode(img.as_bytes(), 64, 32), Err(Error::CrcMismatch { .. })));
/// # }
/// ```
pub fn decode(bytes: &[u8], max_input: usize, max_hidden: usize) -> Result<DecodedImage<'_>, Error> {
    const MIN_LEN: usize = 4 + 1 + CRC_LEN;
    if bytes.len() < MIN_LEN {
        return Err(Error::Truncated { needed: MIN_LEN, available: bytes.len() });
    }
    if !(bytes.as_ptr() as usize).is_multiple_of(4) {
        return Err(Error::Misaligned { required: 4 });
    }
    let (header, layout, header_len) = read_header(bytes, max_input, max_hidden)?;
    if bytes.len() != layout.image_len() {
        return Err(Error::LengthMismatch { expected: layout.image_len(), found: bytes.len() });
    }

    let (contents, trailer) = bytes.split_at(layout.payload_end);
    let stored = u32::from_le_bytes([trailer[0], trailer[1], trailer[2], trailer[3]]);
    let computed = CRC.checksum(contents);
    if stored != computed {
        return Err(Error::CrcMismatch { stored, computed });
    }

    let image = DecodedImage { header, layout, bytes };
    check_padding(&image, header_len)?;
    check_values(&image)?;
    Ok(image)
}

/// Parses and validates the header at the start of `bytes`.
fn read_header(bytes: &[u8], max_input: usize, max_hidden: usize) -> Result<(Header, Layout, usize), Error> {
    let (preamble, rest) = postcard::take_from_bytes::<Preamble>(bytes).map_err(|_| Error::BadMagic)?;
    if preamble.magic != MAGIC {
        return Err(Error::BadMagic);
    }
    let (body, rest) = match preamble.version {
        FORMAT_VERSION_PAPER => postcard::take_from_bytes::<HeaderBodyV2>(rest).map(|(b, r)| (b.upgrade(), r)),
        FORMAT_VERSION_PROFILE => postcard::take_from_bytes::<HeaderBodyV3>(rest).map(|(b, r)| (b.upgrade(None), r)),
        FORMAT_VERSION => {
            postcard::take_from_bytes::<(HeaderBodyV3, Provenance)>(rest).map(|((b, p), r)| (b.upgrade(Some(p)), r))
        }
        found => return Err(Error::UnsupportedVersion { found, supported: FORMAT_VERSION }),
    }
    .map_err(|_| Error::MalformedHeader)?;
    let header_len = bytes.len() - rest.len();
    check_canonical(&bytes[..header_len], &body)?;
    let header = Header::validate(&body, max_input, max_hidden)?;
    let layout = Layout::new(&header, header_len)?;
    Ok((header, layout, header_len))
}

/// The header bytes must be exactly what the encoder writes for the decoded
/// values: postcard also reads varints with redundant continuation bytes
/// (the version 2 written `82 00`), which would give one image two encodings.
/// This also rejects a version 3 header with the paper's profile, which is
/// written in version 2, and a version 4 one is always written with its
/// provenance.
fn check_canonical(stored: &[u8], body: &HeaderBody) -> Result<(), Error> {
    let mut buf = [0u8; MAX_HEADER_LEN];
    let len = super::write_header(body, &mut buf).map_err(|_| Error::NonCanonicalHeader)?;
    if buf[..len] != *stored {
        return Err(Error::NonCanonicalHeader);
    }
    Ok(())
}

/// The full length of the image that starts at `region`, read from its header,
/// for firmware whose image slot is larger than the image. The result is not
/// validated beyond the header: pass `&region[..len]` to [`decode`].
pub fn image_len(region: &[u8], max_input: usize, max_hidden: usize) -> Result<usize, Error> {
    let (_, layout, _) = read_header(region, max_input, max_hidden)?;
    if layout.image_len() > region.len() {
        return Err(Error::Truncated { needed: layout.image_len(), available: region.len() });
    }
    Ok(layout.image_len())
}

/// Every array span of the layout, in payload order.
fn spans_in_order(layout: &Layout) -> impl Iterator<Item = Span> + '_ {
    [layout.norm_mean, layout.norm_std].into_iter().chain(
        layout.layers.iter().flat_map(|l| [l.weight, l.bias, l.multiplier, l.shift, l.output_scale, l.weight_scale]),
    )
}

/// Bytes between the header and the arrays, and between arrays, must be zero,
/// so an image has exactly one valid encoding.
fn check_padding(image: &DecodedImage<'_>, header_len: usize) -> Result<(), Error> {
    let mut covered = header_len;
    for span in spans_in_order(&image.layout).filter(|s| s.len > 0) {
        if image.bytes[covered..span.start].iter().any(|&b| b != 0) {
            return Err(Error::NonZeroReserved);
        }
        covered = span.end();
    }
    Ok(())
}

fn check_finite(values: &[f32], section: Section) -> Result<(), Error> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Error::NonFiniteWeight { section, index }),
        None => Ok(()),
    }
}

fn check_scales(values: &[f32], section: Section) -> Result<(), Error> {
    match values.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
        Some(index) => Err(Error::NonPositiveScale { section, index }),
        None => Ok(()),
    }
}

fn check_values(image: &DecodedImage<'_>) -> Result<(), Error> {
    let layout = &image.layout;
    if image.header.normalization {
        check_finite(image.f32s(layout.norm_mean), Section::NormMean)?;
        check_scales(image.f32s(layout.norm_std), Section::NormStd)?;
    }
    for (l, spans) in layout.layers.iter().enumerate() {
        let n = l as u8;
        match image.header.kind {
            super::Kind::F32 => {
                check_finite(image.f32s(spans.weight), Section::Weight(n))?;
                check_finite(image.f32s(spans.bias), Section::Bias(n))?;
            }
            super::Kind::Q8 => {
                check_scales(image.f32s(spans.weight_scale), Section::WeightScale(n))?;
                if spans.output_scale.len > 0 {
                    check_scales(image.f32s(spans.output_scale), Section::OutputScale)?;
                }
                let multipliers = image.i32s(spans.multiplier);
                if let Some(row) = multipliers.iter().position(|&m| !quant::valid_multiplier(m)) {
                    return Err(Error::InvalidRequantization { section: Section::Multiplier(n), index: row });
                }
                let shifts = image.i32s(spans.shift);
                if let Some(row) = shifts.iter().position(|&s| !quant::valid_shift(s)) {
                    return Err(Error::InvalidRequantization { section: Section::Shift(n), index: row });
                }
                check_q8_padding(image.bytes_of(spans.weight), spans.out_dim, spans.in_dim)?;
            }
        }
    }
    Ok(())
}

/// The q8 padding weights (columns past `in_dim` in each row, whole rows past
/// `out_dim` in the last quad) must be stored zeros: the kernels multiply them
/// by zero activations, so any other value would be a second encoding of the
/// same selector.
fn check_q8_padding(weights: &[u8], out_dim: usize, in_dim: usize) -> Result<(), Error> {
    let rows = out_dim.div_ceil(Q8_QUAD) * Q8_QUAD;
    let row_len = q8_row_len(in_dim);
    for row in 0..rows {
        let first_pad = if row < out_dim { in_dim } else { 0 };
        for col in first_pad..row_len {
            if weights.get(q8_index(row, col, in_dim)) != Some(&q8_stored_byte(row, 0)) {
                return Err(Error::NonZeroReserved);
            }
        }
    }
    Ok(())
}
