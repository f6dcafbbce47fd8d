//! A decoded image that owns its bytes: selector-core's model borrows the
//! image it decoded (the firmware's lives in flash for ever), and a Python
//! object must own both.

use selector_core::encode::AlignedImage;
use selector_core::executor::{MAX_HIDDEN, MAX_INPUT};
use selector_core::{Error, Model};

/// The firmware's model type: the same scratch limits as the MCU's.
pub type FirmwareModel = Model<'static, MAX_INPUT, MAX_HIDDEN>;

/// Image bytes that stay where they are for as long as this lives.
pub struct OwnedBytes {
    image: AlignedImage,
}

impl OwnedBytes {
    /// Copies `bytes` into an aligned buffer.
    pub fn new(bytes: &[u8]) -> Self {
        OwnedBytes { image: AlignedImage::from_bytes(bytes) }
    }

    /// The bytes, for a borrower that does not outlive `self`.
    ///
    /// # Safety
    /// The caller must drop every value holding the returned slice before
    /// `self`. The buffer itself never moves or changes: it is a heap
    /// allocation that `OwnedBytes` neither mutates nor frees before drop.
    pub unsafe fn as_static(&self) -> &'static [u8] {
        // SAFETY: see above; the lifetime is widened, the memory stays valid
        // until `self` drops, and the caller's borrowers drop first.
        unsafe { std::mem::transmute::<&[u8], &'static [u8]>(self.image.as_bytes()) }
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        self.image.as_bytes()
    }
}

/// A model decoded once from bytes it owns.
pub struct OwnedModel {
    // Declared before `bytes`, so it drops first: it borrows them.
    model: FirmwareModel,
    bytes: OwnedBytes,
}

impl OwnedModel {
    /// Decodes and validates `bytes` (a copy is kept).
    ///
    /// # Errors
    /// The image does not decode.
    pub fn decode(bytes: &[u8]) -> Result<Self, Error> {
        let bytes = OwnedBytes::new(bytes);
        // SAFETY: the model is stored beside `bytes` and dropped before them
        // (field order), and is never handed out beyond `&self`.
        let model = FirmwareModel::decode(unsafe { bytes.as_static() })?;
        Ok(OwnedModel { model, bytes })
    }

    /// The model (borrowed no longer than `self`).
    pub fn model(&self) -> &Model<'_, MAX_INPUT, MAX_HIDDEN> {
        &self.model
    }

    /// The image bytes.
    pub fn bytes(&self) -> &[u8] {
        self.bytes.as_bytes()
    }
}
