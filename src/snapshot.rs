//! The snapshot format: a header that says what the file holds and checks it, then the
//! simulation (issue 20).
//!
//! Layout, little-endian:
//!
//! | bytes | field |
//! |---|---|
//! | 8 | magic `SLODSNAP` |
//! | 2 | format version ([`VERSION`]) |
//! | 1 | engine kind ([`EngineKind`]) |
//! | 1 | motion model: 0 rigid, 1 linear, 255 none (a baseline) |
//! | 8 | scene digest ([`digest`] of the scene the engine was made from) |
//! | 8 | payload length |
//! | 4 | CRC-32 of the 28 bytes above and the payload |
//! | n | payload: the engine, serialised with postcard 1 (a stable, documented wire format) |
//!
//! Reading checks everything before decoding anything: the magic, the version, the length
//! against the bytes there, the checksum, the kind against the engine asked for, and (for the
//! engines' `load_for`) the scene digest against the scene the caller names. Each
//! mismatch is its own [`SnapshotError`], naming what was expected and what was found, so a
//! corrupted, truncated or foreign file is an error, never a silent load or a panic.
//!
//! **Why postcard.** bincode 1.3, used before, is unmaintained (RUSTSEC-2025-0141).
//! `cargo run --release --example snapshot_formats` on the large fountain (905k particles,
//! 2-core Xeon, best of three alternated rounds, 2026-12-17): bincode 56.1 MB, encode 1318 /
//! decode 1357 MB/s; postcard 51.6 MB, 973 / 1471 MB/s; bitcode 55.5 MB, 742 / 1750 MB/s.
//! Postcard is the smallest, decodes faster than bincode, and has a specified wire format.

#[cfg(feature = "snapshot")]
use crate::error::Result;
use crate::error::SlodError;
use crate::motion::MotionModel;

/// The file's first bytes.
pub const MAGIC: &[u8; 8] = b"SLODSNAP";
/// The format version this build writes and reads. Version 1 had no scene digest; version 2
/// no stored wind Jacobians ([`crate::motion::WindJacobianBlock`]) or floor-test due times;
/// version 3 no collision-test due times; version 4 no stored turbulent wind at the centres
/// (the expansion of [`crate::motion::WindJacobianBlock`]); version 5 no loose-particle
/// rejoin state (`rehome`'s quiet flag and cycle); a build reads only its own version, and
/// any other is [`SnapshotError::Version`].
pub const VERSION: u16 = 6;
/// Header bytes before the checksum.
const FIELDS: usize = 8 + 2 + 1 + 1 + 8 + 8;
/// Header bytes in all.
pub const HEADER: usize = FIELDS + 4;

/// Which engine a snapshot holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EngineKind {
    /// [`crate::system::SlodSim`]: a field system under SLOD.
    FieldSlod,
    /// [`crate::system::BaselineSim`]: a field system, every particle.
    FieldBaseline,
    /// [`crate::system::SlodNbody`]: an N-body system under SLOD.
    NbodySlod,
    /// [`crate::system::NbodyBaseline`]: an N-body system, every body.
    NbodyBaseline,
}

impl EngineKind {
    #[cfg(feature = "snapshot")]
    fn byte(self) -> u8 {
        match self {
            EngineKind::FieldSlod => 1,
            EngineKind::FieldBaseline => 2,
            EngineKind::NbodySlod => 3,
            EngineKind::NbodyBaseline => 4,
        }
    }

    #[cfg(feature = "snapshot")]
    fn of(b: u8) -> Option<Self> {
        Some(match b {
            1 => EngineKind::FieldSlod,
            2 => EngineKind::FieldBaseline,
            3 => EngineKind::NbodySlod,
            4 => EngineKind::NbodyBaseline,
            _ => return None,
        })
    }
}

impl std::fmt::Display for EngineKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            EngineKind::FieldSlod => "field SLOD",
            EngineKind::FieldBaseline => "field no-SLOD",
            EngineKind::NbodySlod => "N-body SLOD",
            EngineKind::NbodyBaseline => "N-body no-SLOD",
        })
    }
}

/// Why a snapshot was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SnapshotError {
    /// The file does not start with [`MAGIC`].
    #[error("not a slod snapshot (its first bytes are not SLODSNAP)")]
    NotASnapshot,
    /// Written by another format version.
    #[error("format version {found}, this build reads version {supported}")]
    Version {
        /// The file's.
        found: u16,
        /// This build's.
        supported: u16,
    },
    /// Fewer bytes than the header announces.
    #[error("truncated: {expected} bytes announced, {found} present")]
    Truncated {
        /// Header and payload, as announced.
        expected: u64,
        /// What the file holds.
        found: u64,
    },
    /// The bytes do not match their checksum (corrupted).
    #[error("checksum mismatch: the header says {expected:08x}, the bytes give {found:08x}")]
    Checksum {
        /// The header's.
        expected: u32,
        /// Of the bytes read.
        found: u32,
    },
    /// An engine kind byte no build writes.
    #[error("unknown engine kind {0}")]
    UnknownKind(u8),
    /// A snapshot made from another scene than the one named with it.
    #[error(
        "the snapshot was made from another scene (scene digest {found:016x}; the scene named \
         has {expected:016x})"
    )]
    WrongScene {
        /// The named scene's digest.
        expected: u64,
        /// The file's.
        found: u64,
    },
    /// A snapshot of another engine.
    #[error("the snapshot holds the {found} engine, not the {expected} one asked for")]
    WrongKind {
        /// The engine loading.
        expected: EngineKind,
        /// The file's.
        found: EngineKind,
    },
    /// Checked, and still does not decode (a bug, or a file written by another build of this
    /// version).
    #[error("the payload does not decode: {0}")]
    Decode(String),
    /// The simulation could not be encoded or written.
    #[error("could not write: {0}")]
    Write(String),
    /// The bytes could not be read.
    #[error("could not read: {0}")]
    Read(String),
}

impl From<SnapshotError> for SlodError {
    fn from(e: SnapshotError) -> Self {
        SlodError::Snapshot(e)
    }
}

/// What a snapshot's header says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// The engine.
    pub kind: EngineKind,
    /// Its motion model (`None` for a baseline).
    pub model: Option<MotionModel>,
    /// The [`digest`] of the scene the engine was made from.
    pub scene: u64,
}

/// A 64-bit digest of `value`: FNV-1a over its postcard encoding. Deterministic across runs,
/// machines and thread counts (the encoding is), so that a snapshot names the scene it was
/// made from. Not a cryptographic hash: it tells scenes apart, it does not authenticate.
#[cfg(feature = "snapshot")]
pub fn digest<T: serde::Serialize + ?Sized>(value: &T) -> u64 {
    let bytes = postcard::to_allocvec(value).unwrap_or_default();
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Without snapshots there is no digest to write: 0.
#[cfg(not(feature = "snapshot"))]
pub fn digest<T: serde::Serialize + ?Sized>(_value: &T) -> u64 {
    0
}

#[cfg(feature = "snapshot")]
fn model_byte(m: Option<MotionModel>) -> u8 {
    match m {
        Some(MotionModel::Rigid) => 0,
        Some(MotionModel::Linear) => 1,
        None => 255,
    }
}

#[cfg(feature = "snapshot")]
/// Writes `value` as a snapshot of engine `kind` under `model`.
pub(crate) fn write<T: serde::Serialize>(
    mut w: impl std::io::Write,
    kind: EngineKind,
    model: Option<MotionModel>,
    scene: u64,
    value: &T,
) -> Result<()> {
    let payload = postcard::to_allocvec(value).map_err(|e| SnapshotError::Write(e.to_string()))?;
    let mut head = Vec::with_capacity(HEADER);
    head.extend_from_slice(MAGIC);
    head.extend_from_slice(&VERSION.to_le_bytes());
    head.push(kind.byte());
    head.push(model_byte(model));
    head.extend_from_slice(&scene.to_le_bytes());
    head.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let mut crc = crc32fast::Hasher::new();
    crc.update(&head);
    crc.update(&payload);
    head.extend_from_slice(&crc.finalize().to_le_bytes());
    w.write_all(&head)
        .and_then(|()| w.write_all(&payload))
        .map_err(|e| SnapshotError::Write(e.to_string()).into())
}

#[cfg(feature = "snapshot")]
/// The checks of a snapshot's opening bytes that need no payload: the magic, a whole header,
/// and the version.
fn check_opening(bytes: &[u8]) -> std::result::Result<(), SnapshotError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(SnapshotError::NotASnapshot);
    }
    if bytes.len() < HEADER {
        return Err(SnapshotError::Truncated {
            expected: HEADER as u64,
            found: bytes.len() as u64,
        });
    }
    let version = u16::from_le_bytes([bytes[8], bytes[9]]);
    if version != VERSION {
        return Err(SnapshotError::Version {
            found: version,
            supported: VERSION,
        });
    }
    Ok(())
}

#[cfg(feature = "snapshot")]
/// The header's kind, model and scene digest (the opening bytes checked already).
fn header_fields(bytes: &[u8]) -> std::result::Result<Header, SnapshotError> {
    let kind = EngineKind::of(bytes[10]).ok_or(SnapshotError::UnknownKind(bytes[10]))?;
    let model = match bytes[11] {
        0 => Some(MotionModel::Rigid),
        1 => Some(MotionModel::Linear),
        _ => None,
    };
    let scene = u64::from_le_bytes(bytes[12..20].try_into().expect("eight bytes"));
    Ok(Header { kind, model, scene })
}

#[cfg(feature = "snapshot")]
/// Checks a whole snapshot's header, length and checksum; returns the header and the payload.
pub fn check(bytes: &[u8]) -> std::result::Result<(Header, &[u8]), SnapshotError> {
    check_opening(bytes)?;
    let len = u64::from_le_bytes(bytes[20..28].try_into().expect("eight bytes"));
    let have = (bytes.len() - HEADER) as u64;
    if len > have {
        return Err(SnapshotError::Truncated {
            expected: HEADER as u64 + len,
            found: bytes.len() as u64,
        });
    }
    let payload = &bytes[HEADER..HEADER + len as usize];
    let expected = u32::from_le_bytes(bytes[FIELDS..HEADER].try_into().expect("four bytes"));
    let mut crc = crc32fast::Hasher::new();
    crc.update(&bytes[..FIELDS]);
    crc.update(payload);
    let found = crc.finalize();
    if found != expected || len < have {
        // Trailing bytes are corruption too: the length field or the file is wrong.
        return Err(SnapshotError::Checksum { expected, found });
    }
    Ok((header_fields(bytes)?, payload))
}

#[cfg(feature = "snapshot")]
/// What a snapshot says it holds, from its first [`HEADER`] bytes alone (magic, version and
/// fields; the payload and its checksum are not read): for choosing the engine that loads it,
/// whose `load` then checks the whole file once. A corrupted header can name the wrong
/// engine here; that engine's `load` refuses the file.
pub fn peek(r: impl std::io::Read) -> std::result::Result<Header, SnapshotError> {
    use std::io::Read;
    let mut bytes = Vec::with_capacity(HEADER);
    r.take(HEADER as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| SnapshotError::Read(e.to_string()))?;
    check_opening(&bytes)?;
    header_fields(&bytes)
}

#[cfg(feature = "snapshot")]
/// Reads a snapshot of engine `kind` from `r` (checked whole before anything is decoded).
pub(crate) fn read<T: serde::de::DeserializeOwned>(
    r: impl std::io::Read,
    kind: EngineKind,
) -> Result<T> {
    read_for(r, kind, None)
}

#[cfg(feature = "snapshot")]
/// [`read`], and when `scene` is given, refuses a snapshot made from another scene
/// ([`SnapshotError::WrongScene`]) before decoding it.
pub(crate) fn read_for<T: serde::de::DeserializeOwned>(
    mut r: impl std::io::Read,
    kind: EngineKind,
    scene: Option<u64>,
) -> Result<T> {
    let mut bytes = Vec::new();
    r.read_to_end(&mut bytes)
        .map_err(|e| SnapshotError::Read(e.to_string()))?;
    let (header, payload) = check(&bytes)?;
    if header.kind != kind {
        return Err(SnapshotError::WrongKind {
            expected: kind,
            found: header.kind,
        }
        .into());
    }
    if let Some(expected) = scene.filter(|&d| d != header.scene) {
        return Err(SnapshotError::WrongScene {
            expected,
            found: header.scene,
        }
        .into());
    }
    postcard::from_bytes(payload).map_err(|e| SnapshotError::Decode(e.to_string()).into())
}

#[cfg(feature = "snapshot")]
/// What the snapshot in `bytes` holds, checked (for a program choosing the engine to load it).
pub fn header(bytes: &[u8]) -> Result<Header> {
    Ok(check(bytes)?.0)
}
