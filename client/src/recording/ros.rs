//! Little-endian readers for ROS1 message serialization and ROS2 CDR.

/// A reader over one serialized message. ROS1 packs fields with no padding; CDR aligns each
/// primitive to its size, counted from the end of the 4-byte encapsulation header.
pub(crate) struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
    /// Where alignment is counted from; `None` for ROS1 (no alignment).
    align_origin: Option<usize>,
}

pub(crate) type Result<T> = std::result::Result<T, String>;

impl<'a> Reader<'a> {
    /// A ROS1 message reader.
    pub(crate) fn ros1(data: &'a [u8]) -> Self {
        Self {
            data,
            pos: 0,
            align_origin: None,
        }
    }

    /// A CDR reader; checks the little-endian encapsulation header.
    pub(crate) fn cdr(data: &'a [u8]) -> Result<Self> {
        match data.get(..4) {
            Some([0x00, 0x01, _, _]) => Ok(Self {
                data,
                pos: 4,
                align_origin: Some(4),
            }),
            Some(h) => Err(format!(
                "unsupported CDR encapsulation {h:02x?} (not CDR_LE)"
            )),
            None => Err("message shorter than its CDR header".into()),
        }
    }

    fn align(&mut self, size: usize) {
        if let Some(origin) = self.align_origin {
            let offset = self.pos - origin;
            self.pos += (size - offset % size) % size;
        }
    }

    pub(crate) fn bytes(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|e| *e <= self.data.len());
        let end = end.ok_or_else(|| {
            format!(
                "message ends after {} bytes; {n} more were expected at byte {}",
                self.data.len(),
                self.pos
            )
        })?;
        let out = &self.data[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        self.align(N);
        Ok(self.bytes(N)?.try_into().expect("length checked"))
    }

    pub(crate) fn u8(&mut self) -> Result<u8> {
        Ok(self.array::<1>()?[0])
    }

    pub(crate) fn u32(&mut self) -> Result<u32> {
        self.array().map(u32::from_le_bytes)
    }

    pub(crate) fn f32(&mut self) -> Result<f32> {
        self.array().map(f32::from_le_bytes)
    }

    pub(crate) fn f64(&mut self) -> Result<f64> {
        self.array().map(f64::from_le_bytes)
    }

    /// A length-prefixed string (CDR strings count and carry a terminating NUL).
    pub(crate) fn string(&mut self) -> Result<&'a str> {
        let len = self.u32()? as usize;
        let raw = self.bytes(len)?;
        let raw = raw.strip_suffix(b"\0").unwrap_or(raw);
        std::str::from_utf8(raw).map_err(|_| "a string is not UTF-8".to_owned())
    }

    /// A length-prefixed byte sequence.
    pub(crate) fn blob(&mut self) -> Result<&'a [u8]> {
        let len = self.u32()? as usize;
        self.bytes(len)
    }

    /// `n` doubles.
    pub(crate) fn f64s(&mut self, n: usize) -> Result<Vec<f64>> {
        (0..n).map(|_| self.f64()).collect()
    }

    /// A std_msgs/Header: stamp (ROS1 seq first), frame id. Returns the stamp in ns.
    pub(crate) fn header(&mut self) -> Result<u64> {
        if self.align_origin.is_none() {
            self.u32()?; // seq
        }
        let sec = self.u32()?;
        let nsec = self.u32()?;
        self.string()?;
        Ok(u64::from(sec) * 1_000_000_000 + u64::from(nsec))
    }
}

/// A `sensor_msgs/Image` of 16-bit depth (ROS1 and ROS2 lay its fields out alike): returns
/// (capture ns, width, height, depth).
pub(crate) fn mono16_image(mut r: Reader<'_>) -> Result<(u64, u32, u32, Vec<u16>)> {
    let stamp = r.header()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let encoding = r.string()?.to_owned();
    let big_endian = r.u8()? != 0;
    let step = r.u32()? as usize;
    let pixels = r.blob()?;
    if !matches!(encoding.as_str(), "mono16" | "16UC1") {
        return Err(format!("depth encoding '{encoding}' is not mono16/16UC1"));
    }
    let row = width as usize * 2;
    if step < row || pixels.len() < step * height as usize {
        return Err(format!(
            "{} bytes of pixels with step {step} cannot hold {width}x{height} 16-bit pixels",
            pixels.len()
        ));
    }
    let depth = (0..height as usize)
        .flat_map(|y| pixels[y * step..y * step + row].chunks_exact(2))
        .map(|b| {
            let b = [b[0], b[1]];
            if big_endian {
                u16::from_be_bytes(b)
            } else {
                u16::from_le_bytes(b)
            }
        })
        .collect();
    Ok((stamp, width, height, depth))
}

/// The part of a librealsense topic after `/device_0/sensor_N/`, for any sensor N.
pub(crate) fn sensor_topic(topic: &str) -> Option<&str> {
    let rest = topic.strip_prefix("/device_0/sensor_")?;
    Some(rest.split_once('/')?.1)
}

/// Parses librealsense's `key=value;key=value` strings.
pub(crate) fn key_values(text: &str) -> impl Iterator<Item = (&str, &str)> {
    text.split(';')
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.trim(), v.trim()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_aligns_from_the_encapsulation_header() {
        // header, u8 = 7, pad to 4, u32 = 9, pad to 8, f64 = 1.5
        let mut m = vec![0x00, 0x01, 0, 0, 7, 0, 0, 0, 9, 0, 0, 0];
        m.extend_from_slice(&1.5f64.to_le_bytes());
        let mut r = Reader::cdr(&m).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.u32().unwrap(), 9);
        assert_eq!(r.f64().unwrap(), 1.5);
        assert!(r.u32().unwrap_err().contains("ends after"));
    }

    #[test]
    fn big_endian_cdr_is_refused() {
        assert!(Reader::cdr(&[0, 0, 0, 0]).is_err());
    }

    #[test]
    fn key_values_split() {
        let kv: Vec<_> = key_values("width=64;fx=50.5;model=Brown Conrady").collect();
        assert_eq!(
            kv,
            [("width", "64"), ("fx", "50.5"), ("model", "Brown Conrady")]
        );
    }
}
