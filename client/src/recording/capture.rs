//! stiction's own capture format (`.stcap`): what `stiction record` writes.
//!
//! ```text
//! file    := file_header frame* [index trailer]
//! file_header (32 B) := MAGIC (8) | version u32 | reserved u32 | created_unix_ns u64 | reserved u64
//! frame   := b"FRAM" | header_len u32 | payload_len u32 | crc32 u32
//!            | header (header_len B: the FrameHeader, field by field, little-endian)
//!            | payload (payload_len B: the depth pixels, little-endian, LZ4 block with size prepended)
//! index   := b"INDX" | count u32 | crc32 u32 | reserved u32 | count × frame offset u64
//! trailer (16 B) := index offset u64 | b"STCAPEND"
//! ```
//!
//! `crc32` (IEEE) covers the frame's header and payload bytes; the index's covers its offsets.
//! Every number is little-endian and every float keeps its exact bits.
//!
//! The writer flushes each frame whole, so a reader sees complete frames while the file grows,
//! and a writer that dies mid-frame leaves a file that reads up to its last complete frame
//! (the reader warns where it ends). The index, written on [`CaptureWriter::finish`], is for
//! tools that seek; readers never need it.

use std::fs::File;
use std::io::{BufReader, BufWriter, ErrorKind, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use stiction_shared::{FrameHeader, Intrinsics, Pose};

use super::{FrameSink, RecordedFrame, RecordingError};

/// The first bytes of every capture.
pub const MAGIC: &[u8; 8] = b"STCAP\r\n\x1a";
/// The format version this build writes and reads.
pub const VERSION: u32 = 1;
const FILE_HEADER_LEN: usize = 32;
const FRAME_TAG: &[u8; 4] = b"FRAM";
const INDEX_TAG: &[u8; 4] = b"INDX";
const TRAILER_TAG: &[u8; 8] = b"STCAPEND";
/// Bytes of an encoded [`FrameHeader`].
pub const HEADER_LEN: usize = 140;
/// The largest frame accepted: 4096 × 4096 pixels.
const MAX_PIXELS: usize = 4096 * 4096;

/// Encodes a header field by field.
pub fn encode_header(h: &FrameHeader) -> [u8; HEADER_LEN] {
    let mut out = [0u8; HEADER_LEN];
    let mut w = &mut out[..];
    let mut put = |bytes: &[u8]| {
        let (head, tail) = std::mem::take(&mut w).split_at_mut(bytes.len());
        head.copy_from_slice(bytes);
        w = tail;
    };
    put(&h.protocol_version.to_le_bytes());
    put(&h.width.to_le_bytes());
    put(&h.height.to_le_bytes());
    put(&h.pose_known.to_le_bytes());
    put(&h.sequence.to_le_bytes());
    put(&h.capture_time_ns.to_le_bytes());
    put(&h.publish_time_ns.to_le_bytes());
    put(&h.depth_scale_m.to_le_bytes());
    let i = &h.intrinsics;
    for v in [i.fx, i.fy, i.ppx, i.ppy] {
        put(&v.to_le_bytes());
    }
    put(&i.model.to_le_bytes());
    for c in i.coeffs {
        put(&c.to_le_bytes());
    }
    for t in h.world_from_camera.translation {
        put(&t.to_le_bytes());
    }
    for q in h.world_from_camera.rotation_xyzw {
        put(&q.to_le_bytes());
    }
    debug_assert!(w.is_empty());
    out
}

/// Decodes a header written by [`encode_header`].
pub fn decode_header(bytes: &[u8; HEADER_LEN]) -> FrameHeader {
    let mut pos = 0;
    let mut take = |n: usize| {
        let s = &bytes[pos..pos + n];
        pos += n;
        s
    };
    let u32_ = |s: &[u8]| u32::from_le_bytes(s.try_into().expect("4 bytes"));
    let u64_ = |s: &[u8]| u64::from_le_bytes(s.try_into().expect("8 bytes"));
    let f32_ = |s: &[u8]| f32::from_le_bytes(s.try_into().expect("4 bytes"));
    let f64_ = |s: &[u8]| f64::from_le_bytes(s.try_into().expect("8 bytes"));
    let protocol_version = u32_(take(4));
    let width = u32_(take(4));
    let height = u32_(take(4));
    let pose_known = u32_(take(4));
    let sequence = u64_(take(8));
    let capture_time_ns = u64_(take(8));
    let publish_time_ns = u64_(take(8));
    let depth_scale_m = f32_(take(4));
    let [fx, fy, ppx, ppy] = [0; 4].map(|_| f32_(take(4)));
    let model = u32_(take(4));
    let coeffs = [0; 5].map(|_| f32_(take(4)));
    let translation = [0; 3].map(|_| f64_(take(8)));
    let rotation_xyzw = [0; 4].map(|_| f64_(take(8)));
    FrameHeader {
        protocol_version,
        width,
        height,
        pose_known,
        sequence,
        capture_time_ns,
        publish_time_ns,
        depth_scale_m,
        intrinsics: Intrinsics {
            fx,
            fy,
            ppx,
            ppy,
            model,
            coeffs,
        },
        world_from_camera: Pose {
            translation,
            rotation_xyzw,
        },
    }
}

/// Writes a capture.
#[derive(Debug)]
pub struct CaptureWriter {
    path: PathBuf,
    out: BufWriter<File>,
    offset: u64,
    offsets: Vec<u64>,
}

impl CaptureWriter {
    /// Creates (or truncates) `path` and writes the file header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let file = File::create(path)?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        let created_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let mut header = [0u8; FILE_HEADER_LEN];
        header[..8].copy_from_slice(MAGIC);
        header[8..12].copy_from_slice(&VERSION.to_le_bytes());
        header[16..24].copy_from_slice(&created_ns.to_le_bytes());
        out.write_all(&header)?;
        out.flush()?;
        Ok(Self {
            path: path.to_owned(),
            out,
            offset: FILE_HEADER_LEN as u64,
            offsets: Vec::new(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.offsets.len()
    }

    /// Appends one frame and flushes it to the file.
    pub fn write(&mut self, header: &FrameHeader, depth: &[u16]) -> std::io::Result<()> {
        let header_bytes = encode_header(header);
        let payload = lz4_flex::compress_prepend_size(bytemuck::cast_slice::<u16, u8>(depth));
        let mut crc = crc32fast::Hasher::new();
        crc.update(&header_bytes);
        crc.update(&payload);
        let payload_len = u32::try_from(payload.len())
            .map_err(|_| std::io::Error::new(ErrorKind::InvalidInput, "frame too large"))?;
        self.out.write_all(FRAME_TAG)?;
        self.out.write_all(&(HEADER_LEN as u32).to_le_bytes())?;
        self.out.write_all(&payload_len.to_le_bytes())?;
        self.out.write_all(&crc.finalize().to_le_bytes())?;
        self.out.write_all(&header_bytes)?;
        self.out.write_all(&payload)?;
        self.out.flush()?;
        self.offsets.push(self.offset);
        self.offset += 16 + HEADER_LEN as u64 + u64::from(payload_len);
        Ok(())
    }

    /// Writes the index and trailer and syncs the file to disk.
    pub fn finish(mut self) -> std::io::Result<PathBuf> {
        let index_offset = self.offset;
        let mut crc = crc32fast::Hasher::new();
        for o in &self.offsets {
            crc.update(&o.to_le_bytes());
        }
        self.out.write_all(INDEX_TAG)?;
        self.out
            .write_all(&(self.offsets.len() as u32).to_le_bytes())?;
        self.out.write_all(&crc.finalize().to_le_bytes())?;
        self.out.write_all(&0u32.to_le_bytes())?;
        for o in &self.offsets {
            self.out.write_all(&o.to_le_bytes())?;
        }
        self.out.write_all(&index_offset.to_le_bytes())?;
        self.out.write_all(TRAILER_TAG)?;
        self.out.flush()?;
        self.out.get_ref().sync_all()?;
        Ok(self.path)
    }
}

/// Reads exactly `buf.len()` bytes; `Ok(false)` when the file ends first.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<bool> {
    let mut filled = 0;
    while filled < buf.len() {
        match r.read(&mut buf[filled..]) {
            Ok(0) => return Ok(false),
            Ok(n) => filled += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(true)
}

fn read_file_header(path: &Path, r: &mut impl Read) -> Result<(), RecordingError> {
    let mut header = [0u8; FILE_HEADER_LEN];
    let complete = read_full(r, &mut header)
        .map_err(|e| RecordingError::file(path, format!("cannot read: {e}")))?;
    if !complete || &header[..8] != MAGIC {
        return Err(RecordingError::file(
            path,
            "not a stiction capture (bad file header)",
        ));
    }
    let version = u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(RecordingError::file(
            path,
            format!("capture format version {version}; this build reads version {VERSION}"),
        ));
    }
    Ok(())
}

/// Checks the file header.
pub(crate) fn check(path: &Path) -> Result<(), RecordingError> {
    let mut file =
        File::open(path).map_err(|e| RecordingError::file(path, format!("cannot open: {e}")))?;
    read_file_header(path, &mut file)
}

/// The outcome of reading one record.
enum Next {
    Frame(RecordedFrame),
    /// The index: no frames follow.
    End,
    /// The file ends inside this record: a writer died mid-frame, or is still writing.
    Truncated {
        at: u64,
    },
}

fn read_record(
    path: &Path,
    r: &mut BufReader<File>,
    index: usize,
    offset: u64,
) -> Result<Next, RecordingError> {
    let bad = |reason: String| RecordingError::frame(path, index, reason);
    let io = |e: std::io::Error| bad(format!("cannot read: {e}"));
    let mut tag = [0u8; 16];
    if !read_full(r, &mut tag).map_err(io)? {
        return Ok(Next::Truncated { at: offset });
    }
    if &tag[..4] == INDEX_TAG {
        return Ok(Next::End);
    }
    if &tag[..4] != FRAME_TAG {
        return Err(bad(format!(
            "no frame at byte {offset} (found {:02x?})",
            &tag[..4]
        )));
    }
    let header_len = u32::from_le_bytes(tag[4..8].try_into().expect("4 bytes")) as usize;
    let payload_len = u32::from_le_bytes(tag[8..12].try_into().expect("4 bytes")) as usize;
    let crc = u32::from_le_bytes(tag[12..16].try_into().expect("4 bytes"));
    if header_len != HEADER_LEN {
        return Err(bad(format!(
            "frame header of {header_len} bytes, expected {HEADER_LEN}"
        )));
    }
    let max_payload = lz4_flex::block::get_maximum_output_size(MAX_PIXELS * 2) + 4;
    if payload_len > max_payload {
        return Err(bad(format!(
            "payload of {payload_len} bytes is larger than any frame"
        )));
    }
    let mut header_bytes = [0u8; HEADER_LEN];
    let mut payload = vec![0u8; payload_len];
    if !read_full(r, &mut header_bytes).map_err(io)? || !read_full(r, &mut payload).map_err(io)? {
        return Ok(Next::Truncated { at: offset });
    }
    let mut hasher = crc32fast::Hasher::new();
    hasher.update(&header_bytes);
    hasher.update(&payload);
    if hasher.finalize() != crc {
        return Err(bad(format!(
            "checksum mismatch in the frame at byte {offset}: the file is corrupted"
        )));
    }
    let header = decode_header(&header_bytes);
    let pixels = header.pixel_count();
    if pixels == 0 || pixels > MAX_PIXELS {
        return Err(bad(format!(
            "frame of {}x{} pixels",
            header.width, header.height
        )));
    }
    let stored = payload
        .get(..4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize);
    if stored != Some(pixels * 2) {
        return Err(bad(format!(
            "payload holds {stored:?} bytes, but {}x{} needs {}",
            header.width,
            header.height,
            pixels * 2
        )));
    }
    let mut depth = vec![0u16; pixels];
    lz4_flex::block::decompress_into(
        &payload[4..],
        bytemuck::cast_slice_mut::<u16, u8>(&mut depth),
    )
    .map_err(|e| bad(format!("cannot decompress the depth payload: {e}")))?;
    Ok(Next::Frame(RecordedFrame { header, depth }))
}

/// Streams the frames of a capture to `sink`.
pub(crate) fn read(path: &Path, sink: &FrameSink) {
    let mut r = match File::open(path) {
        Ok(f) => BufReader::with_capacity(1 << 20, f),
        Err(e) => {
            sink.send(Err(RecordingError::file(path, format!("cannot open: {e}"))));
            return;
        }
    };
    if let Err(e) = read_file_header(path, &mut r) {
        sink.send(Err(e));
        return;
    }
    let mut index = 0;
    let mut offset = FILE_HEADER_LEN as u64;
    loop {
        match read_record(path, &mut r, index, offset) {
            Ok(Next::Frame(frame)) => {
                if !sink.send(Ok(frame)) {
                    return;
                }
                index += 1;
                offset = r.stream_position().unwrap_or(offset);
            }
            Ok(Next::End) => break,
            Ok(Next::Truncated { at }) => {
                sink.warn(format!(
                    "{}: the capture ends inside frame {index} (byte {at}): it was cut short \
                     (the recorder crashed or is still writing); {index} complete frame(s) read",
                    path.display()
                ));
                break;
            }
            Err(e) => {
                sink.send(Err(e));
                return;
            }
        }
    }
    if index == 0 {
        sink.send(Err(RecordingError::file(
            path,
            "the capture holds no complete frame",
        )));
    }
}

/// Reads the index of a finished capture: the byte offset of every frame. `None` when the
/// capture was not finished (no trailer) or its index is damaged.
pub fn read_index(path: &Path) -> std::io::Result<Option<Vec<u64>>> {
    let mut file = File::open(path)?;
    let len = file.seek(SeekFrom::End(0))?;
    if len < (FILE_HEADER_LEN + 16 + 16) as u64 {
        return Ok(None);
    }
    let mut trailer = [0u8; 16];
    file.seek(SeekFrom::End(-16))?;
    file.read_exact(&mut trailer)?;
    if &trailer[8..] != TRAILER_TAG {
        return Ok(None);
    }
    let index_offset = u64::from_le_bytes(trailer[..8].try_into().expect("8 bytes"));
    if index_offset + 16 > len - 16 {
        return Ok(None);
    }
    file.seek(SeekFrom::Start(index_offset))?;
    let mut head = [0u8; 16];
    file.read_exact(&mut head)?;
    let count = u32::from_le_bytes(head[4..8].try_into().expect("4 bytes")) as u64;
    let crc = u32::from_le_bytes(head[8..12].try_into().expect("4 bytes"));
    if &head[..4] != INDEX_TAG || index_offset + 16 + count * 8 != len - 16 {
        return Ok(None);
    }
    let mut raw = vec![0u8; count as usize * 8];
    file.read_exact(&mut raw)?;
    if crc32fast::hash(&raw) != crc {
        return Ok(None);
    }
    Ok(Some(
        raw.chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use stiction_shared::DistortionModel;

    fn header(seq: u64) -> FrameHeader {
        let mut i = Intrinsics::pinhole(421.3, 421.9, 424.1, 239.7);
        i.model = DistortionModel::InverseBrownConrady as u32;
        i.coeffs = [0.1, -0.2, 0.001, -0.002, 0.03];
        let mut h = FrameHeader::new(
            seq,
            8,
            6,
            0.000_125,
            i,
            Some(Pose {
                translation: [0.1, -0.2, 1.6],
                rotation_xyzw: [1.0, 0.0, 0.0, 0.0],
            }),
        );
        h.capture_time_ns = 123_456_789 + seq;
        h.publish_time_ns = 987_654_321;
        h
    }

    fn depth(seed: u16) -> Vec<u16> {
        (0..48u16)
            .map(|i| i.wrapping_mul(977).wrapping_add(seed))
            .collect()
    }

    fn read_all(path: &Path) -> (Vec<RecordedFrame>, Vec<String>, Option<RecordingError>) {
        let mut rec = super::super::open(path).unwrap();
        let mut frames = Vec::new();
        let mut error = None;
        for f in rec.by_ref() {
            match f {
                Ok(f) => frames.push(f),
                Err(e) => error = Some(e),
            }
        }
        (frames, rec.warnings(), error)
    }

    #[test]
    fn headers_round_trip_bit_exactly() {
        let h = header(3);
        assert_eq!(decode_header(&encode_header(&h)), h);
    }

    #[test]
    fn a_finished_capture_reads_back_with_its_index() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.stcap");
        let mut w = CaptureWriter::create(&path).unwrap();
        for s in 0..3 {
            w.write(&header(s), &depth(s as u16)).unwrap();
        }
        w.finish().unwrap();
        let (frames, warnings, error) = read_all(&path);
        assert!(
            error.is_none() && warnings.is_empty(),
            "{error:?} {warnings:?}"
        );
        assert_eq!(frames.len(), 3);
        for (s, f) in frames.iter().enumerate() {
            assert_eq!(f.header, header(s as u64));
            assert_eq!(f.depth, depth(s as u16));
        }
        let index = read_index(&path).unwrap().unwrap();
        assert_eq!(index.len(), 3);
        assert_eq!(index[0], FILE_HEADER_LEN as u64);
    }

    #[test]
    fn a_capture_cut_mid_frame_reads_to_its_last_complete_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.stcap");
        let mut w = CaptureWriter::create(&path).unwrap();
        for s in 0..3 {
            w.write(&header(s), &depth(s as u16)).unwrap();
        }
        drop(w); // no index: as if the recorder died
        let full = std::fs::read(&path).unwrap();
        // Cut inside the third frame.
        std::fs::write(&path, &full[..full.len() - 10]).unwrap();
        let (frames, warnings, error) = read_all(&path);
        assert!(error.is_none(), "{error:?}");
        assert_eq!(frames.len(), 2);
        assert_eq!(warnings.len(), 1);
        assert!(warnings[0].contains("inside frame 2"), "{}", warnings[0]);
        assert_eq!(read_index(&path).unwrap(), None);
    }

    #[test]
    fn a_corrupted_frame_is_an_error_naming_file_and_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.stcap");
        let mut w = CaptureWriter::create(&path).unwrap();
        for s in 0..3 {
            w.write(&header(s), &depth(s as u16)).unwrap();
        }
        w.finish().unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        let second = read_index(&path).unwrap().unwrap()[1] as usize;
        bytes[second + 16 + 20] ^= 0x40; // a bit in frame 1's header
        std::fs::write(&path, &bytes).unwrap();
        let (frames, _, error) = read_all(&path);
        assert_eq!(frames.len(), 1);
        let e = error.unwrap();
        assert_eq!(e.frame, Some(1));
        let text = e.to_string();
        assert!(
            text.contains("bad.stcap: frame 1: checksum mismatch"),
            "{text}"
        );
    }

    #[test]
    fn a_file_that_is_no_capture_is_refused_up_front() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.stcap");
        std::fs::write(&path, b"hello").unwrap();
        let e = super::super::open(&path).unwrap_err();
        assert!(e.to_string().contains("not a recording"), "{e}");
        std::fs::write(&path, b"").unwrap();
        assert!(
            super::super::open(&path)
                .unwrap_err()
                .to_string()
                .contains("empty")
        );
    }
}
