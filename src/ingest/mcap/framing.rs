//! The lengths an MCAP file declares, checked against the file's real size before the `mcap` crate
//! reads it: the crate allocates what a record or a chunk says it holds, so one flipped bit in a
//! length would make it ask for exabytes. This walks the top-level records (opcode, length, and for
//! a chunk its header and the records inside an uncompressed chunk, for an attachment its
//! declared lengths) by seeking over their bodies, and returns the largest record the crate may
//! then be allowed to buffer.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use crate::error::{Error, Result};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OPCODE_FOOTER: u8 = 0x02;
const OPCODE_CHUNK: u8 = 0x06;
const OPCODE_ATTACHMENT: u8 = 0x09;
/// Opcode and record length.
const RECORD_PREFIX: u64 = 9;
/// Start time, end time, uncompressed size, uncompressed CRC, the compression string's length.
const CHUNK_FIXED: usize = 8 + 8 + 8 + 4 + 4;

/// How many times its compressed size a zstd chunk can be uncompressed, at most: a zstd block
/// holds at most 128 KiB and takes at least 4 bytes (a 3-byte block header and one RLE byte), so
/// no valid zstd payload expands more than 32768-fold. lz4, which the crate also knows, expands at
/// most about 255-fold. A larger declared size is corrupt, never a real file.
const MAX_CHUNK_EXPANSION: u64 = 32 * 1024;

/// Checks every top-level record length of the MCAP file at `path` against the bytes left in the
/// file, and each chunk's declared uncompressed size against its compressed size (equal when
/// uncompressed, at most [`MAX_CHUNK_EXPANSION`] times it when compressed). Returns the length
/// limit to give the crate: the largest top-level record or declared uncompressed chunk, which no
/// record inside a chunk can exceed. A file too short to walk or without the MCAP magic is left
/// to the crate, which reports it.
pub fn record_length_limit(path: &Path) -> Result<usize> {
    let cannot_read = cannot_read(path);
    let mut file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    let file_len = file.metadata().map_err(&cannot_read)?.len();
    let mut limit = 0u64;
    let mut magic = [0u8; 8];
    if file.read_exact(&mut magic).is_err() || &magic != MAGIC {
        return Ok(usize::try_from(file_len).unwrap_or(usize::MAX));
    }
    let mut at = MAGIC.len() as u64;
    while at + RECORD_PREFIX <= file_len {
        let mut prefix = [0u8; RECORD_PREFIX as usize];
        file.read_exact(&mut prefix).map_err(&cannot_read)?;
        let opcode = prefix[0];
        let mut length_bytes = [0u8; 8];
        length_bytes.copy_from_slice(&prefix[1..]);
        let length = u64::from_le_bytes(length_bytes);
        let body = at + RECORD_PREFIX;
        let left = file_len - body;
        if length > left {
            return Err(corrupt(
                path,
                at,
                opcode,
                format!(
                    "declares a record of {length} bytes but only {left} bytes follow in the file"
                ),
            ));
        }
        limit = limit.max(length);
        if opcode == OPCODE_CHUNK {
            let uncompressed = check_chunk(path, &mut file, at, length)?;
            limit = limit.max(uncompressed);
        }
        if opcode == OPCODE_ATTACHMENT {
            check_attachment(path, &mut file, at, length)?;
        }
        if opcode == OPCODE_FOOTER {
            break;
        }
        at = body + length;
        file.seek(SeekFrom::Start(at)).map_err(&cannot_read)?;
    }
    Ok(usize::try_from(limit).unwrap_or(usize::MAX))
}

/// Checks the header of the chunk record at `at` (its body of `length` bytes follows the prefix;
/// the file is positioned there) and returns its declared uncompressed size.
fn check_chunk(path: &Path, file: &mut File, at: u64, length: u64) -> Result<u64> {
    let bad = |why: String| corrupt(path, at, OPCODE_CHUNK, why);
    let short = || bad(format!("is {length} bytes, too short for a chunk header"));
    let mut fixed = [0u8; CHUNK_FIXED];
    if length < CHUNK_FIXED as u64 {
        return Err(short());
    }
    file.read_exact(&mut fixed).map_err(cannot_read(path))?;
    let u64_at = |i: usize| {
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(&fixed[i..i + 8]);
        u64::from_le_bytes(bytes)
    };
    let uncompressed = u64_at(16);
    let mut name_len = [0u8; 4];
    name_len.copy_from_slice(&fixed[28..32]);
    let name_len = u64::from(u32::from_le_bytes(name_len));
    let records_at = CHUNK_FIXED as u64 + name_len;
    if records_at + 8 > length {
        return Err(short());
    }
    let mut compression = vec![0u8; name_len as usize];
    let mut records_len = [0u8; 8];
    file.read_exact(&mut compression)
        .and_then(|()| file.read_exact(&mut records_len))
        .map_err(cannot_read(path))?;
    let compressed = u64::from_le_bytes(records_len);
    let room = length - records_at - 8;
    if compressed > room {
        return Err(bad(format!(
            "declares {compressed} bytes of records but holds {room}"
        )));
    }
    let compression = String::from_utf8_lossy(&compression);
    let most = if compression.is_empty() {
        compressed
    } else {
        compressed.saturating_mul(MAX_CHUNK_EXPANSION)
    };
    if uncompressed > most {
        return Err(bad(format!(
            "declares an uncompressed size of {uncompressed} bytes for {compressed} bytes of {} records (expected {})",
            if compression.is_empty() {
                "uncompressed".to_string()
            } else {
                format!("{compression}-compressed")
            },
            if compression.is_empty() {
                format!("{compressed}, the same size")
            } else {
                format!("at most {MAX_CHUNK_EXPANSION} times the compressed size, {most}")
            }
        )));
    }
    if compression.is_empty() {
        check_inner_records(path, file, at, compressed)?;
    }
    Ok(uncompressed)
}

/// Checks that the attachment record at `at` (its body of `length` bytes follows the prefix; the
/// file is positioned there) holds what its header declares: log and create times, name and
/// media type strings, the data length, that many bytes and a CRC (the crate slices the body by
/// them unchecked).
fn check_attachment(path: &Path, file: &mut File, at: u64, length: u64) -> Result<()> {
    let bad = |why: String| corrupt(path, at, OPCODE_ATTACHMENT, why);
    let read =
        |file: &mut File, bytes: &mut [u8]| file.read_exact(bytes).map_err(cannot_read(path));
    let mut used = 16u64; // log time, create time
    if used > length {
        return Err(bad(format!(
            "is {length} bytes, too short for an attachment header"
        )));
    }
    file.seek(SeekFrom::Current(16))
        .map_err(cannot_read(path))?;
    for field in ["name", "media type"] {
        if used + 4 > length {
            return Err(bad(format!("ends inside the attachment's {field} length")));
        }
        let mut len = [0u8; 4];
        read(file, &mut len)?;
        let len = u64::from(u32::from_le_bytes(len));
        used += 4 + len;
        if used > length {
            return Err(bad(format!(
                "declares an attachment {field} of {len} bytes beyond its {length} bytes"
            )));
        }
        file.seek(SeekFrom::Current(len as i64))
            .map_err(cannot_read(path))?;
    }
    if used + 8 > length {
        return Err(bad("ends inside the attachment's data length".into()));
    }
    let mut data_len = [0u8; 8];
    read(file, &mut data_len)?;
    let data_len = u64::from_le_bytes(data_len);
    let room = length - used - 8;
    if data_len.checked_add(4).is_none_or(|needed| needed > room) {
        return Err(bad(format!(
            "declares {data_len} bytes of attachment data and a CRC where {room} bytes follow"
        )));
    }
    Ok(())
}

/// Walks the records of the uncompressed chunk at `at` (`records_len` bytes from the file's
/// position), seeking over their bodies: each must end inside the chunk (the crate subtracts their
/// lengths from what the chunk has left without checking).
fn check_inner_records(path: &Path, file: &mut File, at: u64, records_len: u64) -> Result<()> {
    let bad = |why: String| corrupt(path, at, OPCODE_CHUNK, why);
    let mut offset = 0u64;
    while offset < records_len {
        let left = records_len - offset;
        if left < RECORD_PREFIX {
            return Err(bad(format!(
                "ends {left} bytes into a record's {RECORD_PREFIX}-byte opcode and length (its records are {records_len} bytes)"
            )));
        }
        let mut prefix = [0u8; RECORD_PREFIX as usize];
        file.read_exact(&mut prefix).map_err(cannot_read(path))?;
        let mut length = [0u8; 8];
        length.copy_from_slice(&prefix[1..]);
        let length = u64::from_le_bytes(length);
        if length > left - RECORD_PREFIX {
            return Err(bad(format!(
                "holds a record (opcode {:#04x}) of {length} bytes at byte {offset} of its records, but only {} bytes of them follow",
                prefix[0],
                left - RECORD_PREFIX
            )));
        }
        file.seek(SeekFrom::Current(length as i64))
            .map_err(cannot_read(path))?;
        offset += RECORD_PREFIX + length;
    }
    Ok(())
}

/// The error of a read that failed on `path`.
fn cannot_read(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::input(path, format!("cannot read: {e}"))
}

fn corrupt(path: &Path, at: u64, opcode: u8, why: String) -> Error {
    Error::input(
        path,
        format!(
            "not a readable MCAP file: the record at byte {at} (opcode {opcode:#04x}) {why} (expected a complete MCAP file; `mcap recover` can repair a truncated one)"
        ),
    )
}
