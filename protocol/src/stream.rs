//! WebSocket session protocol (`/v1/scenes/{id}/stream`).
//!
//! The client sends JSON text [`ControlMessage`]s; the server answers with JSON text
//! [`ServerMessage`]s and binary frames. A binary frame is a fixed [`FrameHeader`] of
//! [`FrameHeader::LEN`] bytes, little-endian, followed by the encoded image:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `RLFR` |
//! | 4 | 2 | header version ([`FrameHeader::VERSION`]) |
//! | 6 | 2 | header length in bytes ([`FrameHeader::LEN`]) |
//! | 8 | 4 | frame sequence number (0, 1, 2, … per session) |
//! | 12 | 4 | sequence number of the last control message the frame reflects |
//! | 16 | 4 | width, pixels |
//! | 20 | 4 | height, pixels |
//! | 24 | 1 | image format: 0 PNG, 1 JPEG, 2 OpenEXR |
//! | 25 | 3 | zero |
//! | 28 | 4 | evaluate time, µs |
//! | 32 | 4 | rasterize time, µs |
//! | 36 | 4 | encode time, µs |
//! | 40 | 4 | lighting time, µs: projecting the environment and approximating it, and the background |
//!
//! Version 1 headers (40 bytes, before the lighting time) still decode, with a lighting time of 0.

use serde::{Deserialize, Serialize};

use crate::api::{BackdropSpec, ImageFormat, LightingSpec, OutputSpec, SceneInfo, ViewSpec};
use crate::lighting::LightingTerm;

/// Client → server.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ControlMessage {
    /// Must come first.
    Hello {
        /// [`crate::PROTOCOL_VERSION`].
        protocol_version: u32,
        /// API key, when the server requires one.
        #[serde(default)]
        token: Option<String>,
    },
    /// Replaces the lighting.
    SetLighting {
        /// Client's sequence number of this message.
        seq: u32,
        /// The lighting.
        lighting: LightingSpec,
    },
    /// Changes some coefficients of the current lighting (incremental relighting). A change whose RGB
    /// is all zero removes the term.
    UpdateLighting {
        /// Sequence number.
        seq: u32,
        /// Basis resolution the indices refer to.
        resolution: u32,
        /// New values.
        changes: Vec<LightingTerm>,
        /// The environment the changed lighting was computed from, shown behind the scene as
        /// `set_backdrop` would show it, in the same step: a drag that turns the environment then
        /// sends one message an edit, and no frame shows the new lighting over the old backdrop.
        /// Absent: the backdrop stays as it is.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        backdrop: Option<crate::api::BackdropSpec>,
    },
    /// Replaces the view.
    SetView {
        /// Sequence number.
        seq: u32,
        /// The view.
        view: ViewSpec,
    },
    /// Sets what the `environment` background shows while the lighting stays as it is: the full
    /// map of `backdrop`, or (`None`) what the lighting's coefficients reconstruct. A client that
    /// computes coefficients from an environment sends it beside them (and again when its
    /// rotation or exposure changes, which `update_lighting` deltas carry). A later `set_lighting`
    /// replaces it, with the environment it names (or its coefficients' `backdrop`) or none.
    SetBackdrop {
        /// Sequence number.
        seq: u32,
        /// The environment shown.
        #[serde(default)]
        backdrop: Option<BackdropSpec>,
    },
    /// Replaces the output encoding.
    SetOutput {
        /// Sequence number.
        seq: u32,
        /// The output.
        output: OutputSpec,
    },
    /// Changes material parameters (modes with swappable BRDFs).
    SetMaterial {
        /// Sequence number.
        seq: u32,
        /// Parameters, mode-specific.
        #[cfg_attr(feature = "openapi", schema(value_type = Object))]
        material: serde_json::Value,
    },
    /// Selects the relighting mode.
    SetMode {
        /// Sequence number.
        seq: u32,
        /// Mode name (`GET /v1/scenes/{id}` lists them).
        mode: String,
    },
    /// The client has received frame `frame` (and every frame before it).
    Ack {
        /// Frame sequence number.
        frame: u32,
    },
}

impl ControlMessage {
    /// Parses a control message from JSON text: exactly what `serde_json::from_str` gives, the
    /// same message or the same error, only faster for `update_lighting`, the message a client
    /// sends for every edit. serde's derived parser of a tagged enum copies the whole message into
    /// a tree of its own before it reads the variant; the direct parse of an `update_lighting`
    /// body took a third of the time for a 32-term delta, and that copy was 2-3% of the server's
    /// CPU at 128 sessions editing 30 times a second (2026-12-25).
    ///
    /// The direct parse accepts only what the derived one accepts, with the same values (an
    /// object of just the variant's fields, its tag the string `"update_lighting"`); anything
    /// else, every error included, goes to the derived parser, so errors read as they always did.
    /// A test and the control-message fuzz target hold the two together.
    pub fn parse(text: &str) -> Result<Self, serde_json::Error> {
        if let Ok(UpdateLightingBody {
            seq,
            resolution,
            changes,
            backdrop,
            ..
        }) = serde_json::from_str(text)
        {
            return Ok(Self::UpdateLighting {
                seq,
                resolution,
                changes,
                backdrop,
            });
        }
        serde_json::from_str(text)
    }
}

/// [`ControlMessage::UpdateLighting`] on the wire, tag included, parsed directly.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UpdateLightingBody {
    #[serde(rename = "type")]
    _tag: UpdateLightingTag,
    seq: u32,
    resolution: u32,
    changes: Vec<LightingTerm>,
    #[serde(default)]
    backdrop: Option<crate::api::BackdropSpec>,
}

/// The one tag [`UpdateLightingBody`] takes.
#[derive(Deserialize)]
enum UpdateLightingTag {
    #[serde(rename = "update_lighting")]
    UpdateLighting,
}

/// Server → client (text).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// Answer to hello.
    Welcome {
        /// The scene.
        scene: Box<SceneInfo>,
        /// Frames the server sends ahead of the client's acks.
        max_in_flight: u32,
    },
    /// A recoverable error; the session stays open.
    Error {
        /// Stable code.
        code: String,
        /// Explanation.
        message: String,
        /// The control message it concerns, when known.
        seq: Option<u32>,
    },
}

/// The fixed header of a binary frame message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameHeader {
    /// Frame sequence number.
    pub frame: u32,
    /// Last control message reflected.
    pub control_seq: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Encoding of the payload.
    pub format: ImageFormat,
    /// Evaluate time, µs.
    pub evaluate_us: u32,
    /// Rasterize time, µs.
    pub rasterize_us: u32,
    /// Encode time, µs.
    pub encode_us: u32,
    /// Lighting time, µs (environment projection and approximation, the background).
    pub lighting_us: u32,
}

/// Why a binary frame could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameHeaderError {
    /// Fewer bytes than a header.
    #[error("frame message of {0} bytes is shorter than its {len}-byte header", len = FrameHeader::LEN)]
    Truncated(usize),
    /// Not a frame.
    #[error("bad frame magic")]
    BadMagic,
    /// Unknown header version.
    #[error("frame header version {0} is not supported")]
    Version(u16),
    /// Unknown image format code.
    #[error("unknown image format code {0}")]
    Format(u8),
}

impl FrameHeader {
    /// Magic bytes.
    pub const MAGIC: [u8; 4] = *b"RLFR";
    /// Header version.
    pub const VERSION: u16 = 2;
    /// Header length, bytes.
    pub const LEN: usize = 44;
    /// Length of a version 1 header.
    const LEN_V1: usize = 40;

    /// The header's bytes.
    pub fn encode(&self) -> [u8; Self::LEN] {
        let mut b = [0u8; Self::LEN];
        b[0..4].copy_from_slice(&Self::MAGIC);
        b[4..6].copy_from_slice(&Self::VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&(Self::LEN as u16).to_le_bytes());
        let words = [self.frame, self.control_seq, self.width, self.height];
        for (i, w) in words.iter().enumerate() {
            b[8 + 4 * i..12 + 4 * i].copy_from_slice(&w.to_le_bytes());
        }
        b[24] = match self.format {
            ImageFormat::Png => 0,
            ImageFormat::Jpeg => 1,
            ImageFormat::Exr => 2,
        };
        let times = [
            self.evaluate_us,
            self.rasterize_us,
            self.encode_us,
            self.lighting_us,
        ];
        for (i, w) in times.iter().enumerate() {
            b[28 + 4 * i..32 + 4 * i].copy_from_slice(&w.to_le_bytes());
        }
        b
    }

    /// Parses a frame message into its header and image bytes.
    pub fn decode(message: &[u8]) -> Result<(Self, &[u8]), FrameHeaderError> {
        if message.len() < 8 {
            return Err(FrameHeaderError::Truncated(message.len()));
        }
        if message[0..4] != Self::MAGIC {
            return Err(FrameHeaderError::BadMagic);
        }
        let version = u16::from_le_bytes([message[4], message[5]]);
        let least = match version {
            1 => Self::LEN_V1,
            2 => Self::LEN,
            _ => return Err(FrameHeaderError::Version(version)),
        };
        let len = u16::from_le_bytes([message[6], message[7]]) as usize;
        if len < least || message.len() < len {
            return Err(FrameHeaderError::Truncated(message.len()));
        }
        let word = |o: usize| u32::from_le_bytes(message[o..o + 4].try_into().unwrap());
        let format = match message[24] {
            0 => ImageFormat::Png,
            1 => ImageFormat::Jpeg,
            2 => ImageFormat::Exr,
            f => return Err(FrameHeaderError::Format(f)),
        };
        Ok((
            Self {
                frame: word(8),
                control_seq: word(12),
                width: word(16),
                height: word(20),
                format,
                evaluate_us: word(28),
                rasterize_us: word(32),
                encode_us: word(36),
                lighting_us: if version >= 2 { word(40) } else { 0 },
            },
            &message[len..],
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `ControlMessage::parse` and serde's derived parser agree on every text: the same message,
    /// or errors that read the same.
    #[test]
    fn the_direct_parse_gives_what_the_derived_parser_gives() {
        let delta =
            r#""seq": 7, "resolution": 8, "changes": [{"index": 3, "rgb": [0.5, 1, 2e-3]}]"#;
        let texts = [
            format!(r#"{{"type": "update_lighting", {delta}}}"#),
            format!(r#"{{{delta}, "type": "update_lighting"}}"#),
            r#"{"seq": 1, "type": "update_lighting", "resolution": 8, "changes": []}"#.into(),
            format!(r#"{{"type": "update_lighting", {delta}, "backdrop": null}}"#),
            format!(
                r#"{{"type": "update_lighting", {delta}, "backdrop": {{"name": "sunset", "rotation_deg": 30}}}}"#
            ),
            format!(r#"{{"type": "update_lighting", {delta}, "backdrop": {{"name": 3}}}}"#),
            format!(r#"{{"type": "update_lighting", {delta}, "extra": 1}}"#),
            format!(r#"{{"type": "update_lighting", {delta}, "seq": 8}}"#),
            format!(r#"{{"type": "update_lighting", {delta}, "type": "update_lighting"}}"#),
            format!(r#"{{"type": "update_lighting", {delta}, "type": "ack"}}"#),
            format!(r#"{{"type": "ack", {delta}}}"#),
            format!(r#"{{"type": "Update_lighting", {delta}}}"#),
            format!(r#"{{"type": 2, {delta}}}"#),
            format!(r#"{{"type": null, {delta}}}"#),
            format!(r#"{{{delta}}}"#),
            format!(r#"{{"type": "update_lighting", {delta}}} x"#),
            format!(r#" {{"type": "update_lighting", {delta}}} "#),
            format!(r#"[{{"type": "update_lighting", {delta}}}]"#),
            r#"{"type": "update_lighting", "seq": 7, "resolution": 8}"#.into(),
            r#"{"type": "update_lighting", "seq": 7.0, "resolution": 8, "changes": []}"#.into(),
            r#"{"type": "update_lighting", "seq": -1, "resolution": 8, "changes": []}"#.into(),
            r#"{"type": "update_lighting", "seq": 4294967296, "resolution": 8, "changes": []}"#.into(),
            r#"{"type": "update_lighting", "seq": 1, "resolution": 8, "changes": {}}"#.into(),
            r#"{"type": "update_lighting", "seq": 1, "resolution": 8, "changes": [{"index": 1, "rgb": [1, 2]}]}"#.into(),
            r#"{"type": "update_lighting", "seq": 1, "resolution": 8, "changes": [{"index": 1, "rgb": [1e39, 0, 0]}]}"#.into(),
            r#"{"type": "update_lighting", "seq": 1, "resolution": 8, "changes": [{"index": 1, "rgb": [1, 0, 0], "x": 0}]}"#.into(),
            r#"{"type": "update_lighting", "seq": 1, "resolution": 8, "changes": [{"index": 1, "rgb": [0.1, 0.2, 0.30000001192092896]}]}"#.into(),
            r#"{"type": "ack", "frame": 3}"#.into(),
            r#"{"type": "hello", "protocol_version": 2}"#.into(),
            r#"{"type": "set_view", "seq": 2, "view": {"kind": "preset", "name": "front"}}"#.into(),
            r#"{"type": "set_lighting", "seq": 2, "lighting": {"kind": "environment", "name": "sunset", "terms": 9}}"#.into(),
            "{oops".into(),
            "".into(),
        ];
        let mut direct = 0;
        for text in &texts {
            let derived = serde_json::from_str::<ControlMessage>(text);
            let parsed = ControlMessage::parse(text);
            match (&parsed, &derived) {
                (Ok(a), Ok(b)) => assert_eq!(a, b, "{text}"),
                (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string(), "{text}"),
                _ => panic!("{text}: parse gave {parsed:?}, the derived parser {derived:?}"),
            }
            direct += usize::from(serde_json::from_str::<UpdateLightingBody>(text).is_ok());
        }
        // The direct parse itself took the seven well-formed deltas: tag first, last and between,
        // a null and a named backdrop, spaces around, and a float that rounds to f32.
        assert_eq!(direct, 7);
    }

    #[test]
    fn header_bytes_are_exact() {
        let h = FrameHeader {
            frame: 7,
            control_seq: 0x0102_0304,
            width: 512,
            height: 256,
            format: ImageFormat::Jpeg,
            evaluate_us: 1500,
            rasterize_us: 2,
            encode_us: 0xAABB_CCDD,
            lighting_us: 300,
        };
        let b = h.encode();
        let expected: [u8; 44] = [
            b'R', b'L', b'F', b'R', 2, 0, 44, 0, //
            7, 0, 0, 0, 4, 3, 2, 1, 0, 2, 0, 0, 0, 1, 0, 0, //
            1, 0, 0, 0, //
            0xDC, 0x05, 0, 0, 2, 0, 0, 0, 0xDD, 0xCC, 0xBB, 0xAA, 0x2C, 0x01, 0, 0,
        ];
        assert_eq!(b, expected);
        // A version 1 header (40 bytes) decodes with no lighting time.
        let mut v1 = b[..40].to_vec();
        v1[4] = 1;
        v1[6] = 40;
        v1.extend_from_slice(b"IMAGE");
        let (old, image) = FrameHeader::decode(&v1).unwrap();
        assert_eq!(
            (old.lighting_us, old.encode_us, image),
            (0, 0xAABB_CCDD, &b"IMAGE"[..])
        );
        let mut msg = b.to_vec();
        msg.extend_from_slice(b"IMAGE");
        assert_eq!(FrameHeader::decode(&msg).unwrap(), (h, &b"IMAGE"[..]));
        assert_eq!(
            FrameHeader::decode(&msg[..20]),
            Err(FrameHeaderError::Truncated(20))
        );
        assert_eq!(
            FrameHeader::decode(b"XXXX\x01\x00\x28\x00"),
            Err(FrameHeaderError::BadMagic)
        );
        let mut v = msg.clone();
        v[4] = 9;
        assert_eq!(FrameHeader::decode(&v), Err(FrameHeaderError::Version(9)));
        let mut f = msg.clone();
        f[24] = 7;
        assert_eq!(FrameHeader::decode(&f), Err(FrameHeaderError::Format(7)));
    }

    #[test]
    fn control_messages_parse_and_refuse_unknown_fields() {
        let m: ControlMessage = serde_json::from_str(r#"{"type":"update_lighting","seq":3,"resolution":32,"changes":[{"index":5,"rgb":[1,2,3]}]}"#).unwrap();
        assert!(
            matches!(m, ControlMessage::UpdateLighting { seq: 3, resolution: 32, ref changes, backdrop: None } if changes.len() == 1)
        );
        assert!(
            serde_json::from_str::<ControlMessage>(r#"{"type":"ack","frame":1,"extra":0}"#)
                .is_err()
        );
        assert!(serde_json::from_str::<ControlMessage>(r#"{"type":"dance"}"#).is_err());
    }
}
