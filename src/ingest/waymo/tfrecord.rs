//! TFRecord framing: each record is `u64 length | u32 masked CRC-32C of the length bytes | data |
//! u32 masked CRC-32C of the data`, little-endian. Both checksums are verified; a record that is
//! cut short or fails a check is an error naming its byte offset. CRC-32C (Castagnoli) is computed
//! here, slicing by 8 bytes.

use std::io::{self, Read, Write};

/// Records longer than this are taken as a corrupt length (a Waymo frame is about 10 MB).
const MAX_RECORD_BYTES: u64 = 1 << 30;

/// What is wrong with a TFRecord stream, at which byte offset.
#[derive(Debug, thiserror::Error)]
pub enum TfRecordError {
    #[error("record at byte offset {offset}: {what}")]
    Corrupt { offset: u64, what: String },
    #[error("record at byte offset {offset}: cannot read: {source}")]
    Io { offset: u64, source: io::Error },
}

/// One record and where it starts.
#[derive(Clone, Debug)]
pub struct Record {
    /// Byte offset of the record's length field in the stream.
    pub offset: u64,
    pub data: Vec<u8>,
}

/// Reads records one after the other from a byte stream.
pub struct TfRecordReader<R> {
    inner: R,
    offset: u64,
}

impl<R: Read> TfRecordReader<R> {
    pub fn new(inner: R) -> Self {
        Self { inner, offset: 0 }
    }

    /// Bytes consumed so far: the offset of the next record.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// The next record, or `None` at a clean end of the stream (between records).
    pub fn next_record(&mut self) -> Result<Option<Record>, TfRecordError> {
        let offset = self.offset;
        let corrupt = |what: String| TfRecordError::Corrupt { offset, what };
        let mut header = [0u8; 12];
        let got = read_full(&mut self.inner, &mut header)
            .map_err(|source| TfRecordError::Io { offset, source })?;
        if got == 0 {
            return Ok(None);
        }
        if got < header.len() {
            return Err(corrupt(format!(
                "truncated header: the stream ends after {got} of 12 bytes (expected a length and its checksum)"
            )));
        }
        let length_bytes: [u8; 8] = header[..8].try_into().unwrap_or_default();
        let length = u64::from_le_bytes(length_bytes);
        let length_crc = u32::from_le_bytes(header[8..].try_into().unwrap_or_default());
        if masked_crc32c(&length_bytes) != length_crc {
            return Err(corrupt(
                "the length's checksum does not match (expected a TFRecord header; corrupt or not a TFRecord file)".into(),
            ));
        }
        if length > MAX_RECORD_BYTES {
            return Err(corrupt(format!(
                "length {length} bytes is implausible (expected at most {MAX_RECORD_BYTES})"
            )));
        }
        let mut data = vec![0u8; length as usize];
        let got = read_full(&mut self.inner, &mut data)
            .map_err(|source| TfRecordError::Io { offset, source })?;
        if got < data.len() {
            return Err(corrupt(format!(
                "truncated: the stream ends after {got} of {length} data bytes"
            )));
        }
        let mut footer = [0u8; 4];
        let got = read_full(&mut self.inner, &mut footer)
            .map_err(|source| TfRecordError::Io { offset, source })?;
        if got < footer.len() {
            return Err(corrupt(format!(
                "truncated: the stream ends after {got} of the 4 bytes of the data checksum"
            )));
        }
        if masked_crc32c(&data) != u32::from_le_bytes(footer) {
            return Err(corrupt(format!(
                "the data checksum does not match ({length} bytes; expected an intact record)"
            )));
        }
        self.offset += 12 + length + 4;
        Ok(Some(Record { offset, data }))
    }
}

/// Writes one record with both checksums.
pub fn write_record(out: &mut impl Write, data: &[u8]) -> io::Result<()> {
    let length = (data.len() as u64).to_le_bytes();
    out.write_all(&length)?;
    out.write_all(&masked_crc32c(&length).to_le_bytes())?;
    out.write_all(data)?;
    out.write_all(&masked_crc32c(data).to_le_bytes())
}

/// Reads until `buf` is full or the stream ends; returns the bytes read.
fn read_full(reader: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match reader.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}

/// TFRecord's masked CRC: the CRC-32C rotated right by 15 bits plus a constant.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xa282_ead8)
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78).
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    let mut chunks = data.chunks_exact(8);
    for chunk in &mut chunks {
        let low = crc ^ u32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        crc = TABLES[7][(low & 0xff) as usize]
            ^ TABLES[6][((low >> 8) & 0xff) as usize]
            ^ TABLES[5][((low >> 16) & 0xff) as usize]
            ^ TABLES[4][(low >> 24) as usize]
            ^ TABLES[3][chunk[4] as usize]
            ^ TABLES[2][chunk[5] as usize]
            ^ TABLES[1][chunk[6] as usize]
            ^ TABLES[0][chunk[7] as usize];
    }
    for &byte in chunks.remainder() {
        crc = TABLES[0][((crc ^ byte as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// `TABLES[0]` is the byte-wise table; `TABLES[k][b]` is the CRC of byte `b` followed by `k` zero
/// bytes, which lets eight bytes be folded at once.
const TABLES: [[u32; 256]; 8] = crc_tables();

const fn crc_tables() -> [[u32; 256]; 8] {
    let mut tables = [[0u32; 256]; 8];
    let mut b = 0;
    while b < 256 {
        let mut crc = b as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82f6_3b78
            } else {
                crc >> 1
            };
            bit += 1;
        }
        tables[0][b] = crc;
        b += 1;
    }
    let mut k = 1;
    while k < 8 {
        let mut b = 0;
        while b < 256 {
            let previous = tables[k - 1][b];
            tables[k][b] = (previous >> 8) ^ tables[0][(previous & 0xff) as usize];
            b += 1;
        }
        k += 1;
    }
    tables
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        // The check value of CRC-32C (RFC 3720 and the CRC catalogue): "123456789" → 0xE3069283.
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(b""), 0);
        // 32 zero bytes, RFC 3720 B.4.
        assert_eq!(crc32c(&[0u8; 32]), 0x8a91_36aa);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62a8_ab43);
    }

    #[test]
    fn sliced_crc_equals_the_bytewise_crc() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7919 % 251) as u8).collect();
        let mut bytewise = !0u32;
        for &byte in &data {
            bytewise = TABLES[0][((bytewise ^ byte as u32) & 0xff) as usize] ^ (bytewise >> 8);
        }
        for len in [0, 1, 7, 8, 9, 15, 16, 17, 999, 1000] {
            let mut crc = !0u32;
            for &byte in &data[..len] {
                crc = TABLES[0][((crc ^ byte as u32) & 0xff) as usize] ^ (crc >> 8);
            }
            assert_eq!(crc32c(&data[..len]), !crc, "length {len}");
        }
        assert_eq!(crc32c(&data), !bytewise);
    }

    #[test]
    fn records_round_trip_and_damage_is_reported_with_its_offset() {
        let mut stream = Vec::new();
        write_record(&mut stream, b"first").unwrap();
        write_record(&mut stream, b"second record").unwrap();
        let mut reader = TfRecordReader::new(&stream[..]);
        let first = reader.next_record().unwrap().unwrap();
        assert_eq!((first.offset, first.data.as_slice()), (0, &b"first"[..]));
        let second = reader.next_record().unwrap().unwrap();
        assert_eq!(second.offset, 12 + 5 + 4);
        assert_eq!(second.data, b"second record");
        assert!(reader.next_record().unwrap().is_none());

        let truncated = &stream[..stream.len() - 3];
        let mut reader = TfRecordReader::new(truncated);
        reader.next_record().unwrap();
        let error = reader.next_record().unwrap_err().to_string();
        assert!(
            error.contains("offset 21") && error.contains("truncated"),
            "{error}"
        );

        let mut flipped = stream.clone();
        flipped[12 + 2] ^= 0x40;
        let error = TfRecordReader::new(&flipped[..])
            .next_record()
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("offset 0") && error.contains("checksum"),
            "{error}"
        );
    }
}
