//! LZF decompression (Marc Lehmann's liblzf format), as PCL uses for PCD
//! `binary_compressed` data.
//!
//! Hand-written rather than a dependency: the format is frozen, the decoder
//! is thirty lines, and the crates that implement it are either bindings to
//! the C library or little-maintained. Every read and back-reference is
//! bounds-checked, and the output never grows past the size the caller
//! expects, so corrupt input is an error, never a panic or a huge allocation.
//!
//! The stream is a sequence of runs, each starting with a control byte `c`:
//! * `c < 32`: a literal run of `c + 1` bytes follows;
//! * otherwise a back-reference: length `l = c >> 5` (when 7, add the next
//!   byte), offset `o = ((c & 31) << 8) + next byte`; copy `l + 2` bytes
//!   starting `o + 1` bytes behind the end of the output (they may overlap).

/// Decompresses `input` into exactly `expected_len` bytes.
pub(crate) fn decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, String> {
    let mut out: Vec<u8> = Vec::with_capacity(expected_len);
    let mut at = 0;
    let byte = |at: usize| input.get(at).copied().ok_or_else(|| format!("LZF stream ends early at byte {at}"));
    while at < input.len() {
        let control = usize::from(input[at]);
        at += 1;
        if control < 32 {
            let run = control + 1;
            let literal =
                input.get(at..at + run).ok_or_else(|| format!("LZF literal run past the end at byte {at}"))?;
            if out.len() + run > expected_len {
                return Err(format!("LZF data expands past the declared {expected_len} bytes"));
            }
            out.extend_from_slice(literal);
            at += run;
        } else {
            let mut len = control >> 5;
            if len == 7 {
                len += usize::from(byte(at)?);
                at += 1;
            }
            let len = len + 2;
            let offset = ((control & 0x1f) << 8) + usize::from(byte(at)?) + 1;
            at += 1;
            if offset > out.len() {
                return Err(format!("LZF back-reference {offset} bytes behind an output of {} bytes", out.len()));
            }
            if out.len() + len > expected_len {
                return Err(format!("LZF data expands past the declared {expected_len} bytes"));
            }
            let start = out.len() - offset;
            // Byte by byte: the source may overlap what is being written.
            for i in 0..len {
                let b = out[start + i];
                out.push(b);
            }
        }
    }
    if out.len() != expected_len {
        return Err(format!("LZF data decompresses to {} bytes, the header says {expected_len}", out.len()));
    }
    Ok(out)
}

/// A simple greedy LZF compressor, for tests (PCL's writer output is what
/// the reader must accept; this produces the same kinds of runs).
#[cfg(test)]
pub(crate) fn compress(input: &[u8]) -> Vec<u8> {
    use std::collections::HashMap;
    let mut out = Vec::new();
    let mut literal: Vec<u8> = Vec::new();
    let mut last_seen: HashMap<[u8; 3], usize> = HashMap::new();
    let flush = |out: &mut Vec<u8>, literal: &mut Vec<u8>| {
        for chunk in literal.chunks(32) {
            out.push((chunk.len() - 1) as u8);
            out.extend_from_slice(chunk);
        }
        literal.clear();
    };
    let mut i = 0;
    while i < input.len() {
        let candidate = (i + 3 <= input.len())
            .then(|| [input[i], input[i + 1], input[i + 2]])
            .and_then(|key| last_seen.insert(key, i))
            .filter(|&j| i - j <= 8192);
        if let Some(j) = candidate {
            let mut len = 0;
            while i + len < input.len() && len < 264 && input[j + len] == input[i + len] {
                len += 1;
            }
            if len >= 3 {
                flush(&mut out, &mut literal);
                let offset = i - j - 1;
                let l = len - 2;
                if l < 7 {
                    out.push(((l << 5) | (offset >> 8)) as u8);
                } else {
                    out.push(((7 << 5) | (offset >> 8)) as u8);
                    out.push((l - 7) as u8);
                }
                out.push((offset & 0xff) as u8);
                i += len;
                continue;
            }
        }
        literal.push(input[i]);
        i += 1;
    }
    flush(&mut out, &mut literal);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_support::Rng;

    #[test]
    fn a_hand_made_stream_with_an_overlapping_back_reference_decodes() {
        // Literal "ab", then copy 5 bytes from 2 behind: "ababa" → "abababa".
        let stream = [1, b'a', b'b', (3 << 5), 1];
        assert_eq!(decompress(&stream, 7).unwrap(), b"abababa");
        // A long back-reference (length byte) of one repeated byte.
        let stream = [0, b'z', (7 << 5), 20, 0];
        assert_eq!(decompress(&stream, 30).unwrap(), vec![b'z'; 30]);
    }

    #[test]
    fn compressed_data_round_trips_including_long_repeats() {
        let mut rng = Rng(3);
        let mut data: Vec<u8> = (0..5000).map(|i| (i % 17) as u8).collect();
        data.extend((0..3000).map(|_| rng.next_u64() as u8));
        data.extend(std::iter::repeat_n(9u8, 1000));
        let packed = compress(&data);
        assert!(packed.len() < data.len());
        assert_eq!(decompress(&packed, data.len()).unwrap(), data);
    }

    #[test]
    fn corrupt_streams_are_errors() {
        assert!(decompress(&[5, 1, 2], 6).is_err()); // literal past the end
        assert!(decompress(&[0, 1, (1 << 5), 9], 10).is_err()); // reference before the start
        assert!(decompress(&[0, 1, (7 << 5)], 10).is_err()); // missing length byte
        assert!(decompress(&[0, 1, (7 << 5), 255, 0], 10).is_err()); // expands past the declared size
        assert!(decompress(&[0, 1], 2).is_err()); // shorter than declared
        let mut rng = Rng(11);
        for _ in 0..2000 {
            let bytes: Vec<u8> = (0..rng.next_u64() % 64).map(|_| rng.next_u64() as u8).collect();
            let _ = decompress(&bytes, (rng.next_u64() % 512) as usize);
        }
    }
}
