//! The link protocol: round trips, a frame from the wrong side, trailing
//! bytes, and the frame receiver. Runs without the `std` feature.

use selector_core::image::CRC;
use selector_core::link::{
    decode_frame, encode_frame, BootInfo, ChunkPart, Counters, ExecutorConfig, FrameReceiver, HostMessage, McuMessage,
    Mode, Received, HOST_TO_MCU, MCU_TO_HOST,
};
use selector_core::{Error, Execution, FeatureSet, Profile};

/// A frame's bytes without the delimiter.
fn frame_of<T: serde::Serialize + selector_core::link::Direction>(m: &T) -> Vec<u8> {
    let (mut scratch, mut out) = (vec![0u8; 4096], vec![0u8; 4200]);
    let frame = encode_frame(m, &mut scratch, &mut out).unwrap();
    assert_eq!(frame.last(), Some(&0));
    frame[..frame.len() - 1].to_vec()
}

/// COBS-frames raw unframed bytes (direction, message, anything) with a valid CRC.
fn seal(body: &[u8]) -> Vec<u8> {
    let mut raw = body.to_vec();
    raw.extend_from_slice(&CRC.checksum(body).to_le_bytes());
    let mut out = vec![0u8; raw.len() + raw.len() / 254 + 2];
    let n = cobs::encode(&raw, &mut out);
    out.truncate(n);
    out
}

#[test]
fn every_message_round_trips_in_its_direction() {
    let features = [1u8, 2, 3, 4];
    let host = [
        HostMessage::Chunk { seq: 7, first_of_episode: false, features: &features, actions: &[] },
        HostMessage::Chunk { seq: 8, first_of_episode: true, features: &[], actions: &features },
        HostMessage::Tick { step: 3, joints: &[] },
        HostMessage::Tick { step: 4, joints: &features },
        HostMessage::Late { step: 9 },
        HostMessage::Sync,
        HostMessage::Report,
        HostMessage::Configure(ExecutorConfig {
            max_k: 50,
            stale_threshold: Some(0.2),
            stale_min_steps: 10,
            ensembled_fallback: true,
            latency_steps: 6,
        }),
    ];
    for m in &host {
        let mut f = frame_of(m);
        assert_eq!(&decode_frame::<HostMessage<'_>>(&mut f).unwrap(), m);
    }
    let mcu = [
        McuMessage::Boot(BootInfo {
            mode: Mode::Adaptive,
            kind: 1,
            dims: [780, 256, 4, 100],
            image_error: 0,
            chunk_len: 100,
            profile: Profile { execution: Execution::Ensembled, features: FeatureSet::EncoderAndChunk },
        }),
        McuMessage::NeedChunk { seq: 3 },
        McuMessage::Report(Counters { rejected: 2, frames_ok: 5, ..Counters::default() }),
        McuMessage::Rejected { seq: 4, error: 19, part: ChunkPart::Actions, index: 1_234 },
        McuMessage::Configured { config: ExecutorConfig::default(), error: 42 },
    ];
    for m in &mcu {
        let mut f = frame_of(m);
        assert_eq!(&decode_frame::<McuMessage>(&mut f).unwrap(), m);
    }
}

/// The MCU's NeedChunk { seq: 3 } has the postcard bytes that begin the
/// host's Tick { step: 3, .. } (tag 1, varint 3): only the direction byte
/// tells them apart, and a frame from the wrong side is an error both ways.
#[test]
fn a_frame_from_the_wrong_side_is_an_error() {
    let tick = postcard::to_allocvec(&HostMessage::Tick { step: 3, joints: &[] }).unwrap();
    assert!(
        tick.starts_with(&postcard::to_allocvec(&McuMessage::NeedChunk { seq: 3 }).unwrap()),
        "the two tag spaces overlap, so the direction byte is what separates them"
    );
    let mut f = frame_of(&McuMessage::NeedChunk { seq: 3 });
    assert_eq!(decode_frame::<HostMessage<'_>>(&mut f), Err(Error::FrameWrongDirection));
    let mut f = frame_of(&HostMessage::Tick { step: 3, joints: &[] });
    assert_eq!(decode_frame::<McuMessage>(&mut f), Err(Error::FrameWrongDirection));
    // Every host message is refused by the host's decoder of MCU messages, and the reverse.
    for m in [HostMessage::Sync, HostMessage::Report, HostMessage::Late { step: 0 }] {
        assert_eq!(decode_frame::<McuMessage>(&mut frame_of(&m)), Err(Error::FrameWrongDirection));
    }
    // A direction byte that is neither side's.
    let body = postcard::to_allocvec(&HostMessage::Sync).unwrap();
    let mut f = seal(&[&[0x00u8][..], &body].concat());
    assert_eq!(decode_frame::<HostMessage<'_>>(&mut f), Err(Error::FrameUnknown));
    // The same bytes with the right direction byte decode.
    let mut f = seal(&[&[HOST_TO_MCU][..], &body].concat());
    assert_eq!(decode_frame::<HostMessage<'_>>(&mut f), Ok(HostMessage::Sync));
}

#[test]
fn a_frame_with_trailing_bytes_does_not_decode() {
    for extra in [&[0u8][..], &[1], &[0xff, 0xff, 0xff]] {
        let body = postcard::to_allocvec(&HostMessage::Tick { step: 5, joints: &[] }).unwrap();
        let mut f = seal(&[&[HOST_TO_MCU][..], &body, extra].concat());
        assert_eq!(decode_frame::<HostMessage<'_>>(&mut f), Err(Error::FrameTrailingBytes), "{extra:?}");
        let body = postcard::to_allocvec(&McuMessage::NeedChunk { seq: 5 }).unwrap();
        let mut f = seal(&[&[MCU_TO_HOST][..], &body, extra].concat());
        assert_eq!(decode_frame::<McuMessage>(&mut f), Err(Error::FrameTrailingBytes), "{extra:?}");
    }
}

#[test]
fn corrupted_frames_are_errors_never_messages() {
    let good = frame_of(&HostMessage::Tick { step: 77, joints: &[1, 2, 3, 4] });
    for i in 0..good.len() {
        for delta in 1..=255u8 {
            let mut f = good.clone();
            f[i] = f[i].wrapping_add(delta);
            if f.contains(&0) {
                continue; // a delimiter would split the frame before decoding
            }
            assert!(decode_frame::<HostMessage<'_>>(&mut f).is_err(), "byte {i} + {delta} decoded");
        }
    }
    assert!(decode_frame::<HostMessage<'_>>(&mut []).is_err());
    assert_eq!(decode_frame::<HostMessage<'_>>(&mut [1, 1, 1, 1]), Err(Error::FrameCobs));
}

#[test]
fn the_receiver_splits_frames_and_drops_oversized_ones() {
    let mut rx = FrameReceiver::<8>::new();
    let pushed: Vec<Received> = [1u8, 2, 3, 0, 0].iter().map(|&b| rx.push(b)).collect();
    assert_eq!(
        pushed,
        [Received::Pending, Received::Pending, Received::Pending, Received::Frame(3), Received::Pending]
    );
    let results: Vec<Received> = (1..=9u8).chain([0]).map(|b| rx.push(b)).collect();
    assert_eq!(results.last(), Some(&Received::Oversized));
    assert_eq!(rx.push(4), Received::Pending);
    assert_eq!(rx.push(0), Received::Frame(1));
    assert_eq!(rx.frame(1), [4]);
}

/// The episode flag is one byte after `seq`, and the profile two bytes at the
/// end of BootInfo, each its variant index (the header byte): a flipped flag
/// or profile byte is another message, never lost.
#[test]
fn the_episode_flag_and_the_profile_have_fixed_bytes() {
    let chunk = |first| {
        postcard::to_allocvec(&HostMessage::Chunk { seq: 5, first_of_episode: first, features: &[], actions: &[] })
            .unwrap()
    };
    // Variant 0, seq 5, the flag, two empty arrays.
    assert_eq!(chunk(false), [0, 5, 0, 0, 0]);
    assert_eq!(chunk(true), [0, 5, 1, 0, 0]);
    let boot = |profile| BootInfo {
        mode: Mode::Adaptive,
        kind: 0,
        dims: [64, 8, 4, 100],
        image_error: 0,
        chunk_len: 100,
        profile,
    };
    for execution in [Execution::Plain, Execution::Ensembled] {
        for features in [FeatureSet::Encoder, FeatureSet::EncoderAndChunk] {
            let info = boot(Profile { execution, features });
            let bytes = postcard::to_allocvec(&info).unwrap();
            assert_eq!(bytes[bytes.len() - 2..], [execution.to_byte(), features.to_byte()]);
            let mut f = frame_of(&McuMessage::Boot(info));
            assert_eq!(decode_frame::<McuMessage>(&mut f).unwrap(), McuMessage::Boot(info));
        }
    }
    // The encoder features a Chunk carries: D less 3 per candidate for a chunk-feature image.
    assert_eq!(boot(Profile::PAPER).encoder_dim(), 64);
    let chunked = boot(Profile { execution: Execution::Plain, features: FeatureSet::EncoderAndChunk });
    assert_eq!(chunked.encoder_dim(), 64 - 12);
}
