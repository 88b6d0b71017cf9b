//! CRC-16/CCITT-FALSE (also catalogued as CRC-16/IBM-3740 and CRC-16/AUTOSAR).
//!
//! Parameters (Williams/"Rocksoft" model, as in the CRC RevEng catalogue):
//! width 16, poly `0x1021`, init `0xFFFF`, refin false, refout false, xorout `0x0000`,
//! check `0x29B1` (the CRC of the ASCII bytes `"123456789"`).
//!
//! Table-driven, `const`-built table, no allocation.

/// Width-16 polynomial `x^16 + x^12 + x^5 + 1`.
pub const POLY: u16 = 0x1021;
/// Initial register value.
pub const INIT: u16 = 0xFFFF;
/// CRC of `b"123456789"` (the catalogue's check value).
pub const CHECK: u16 = 0x29B1;

const TABLE: [u16; 256] = build_table();

const fn build_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ POLY
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

/// Continue a CRC-16/CCITT-FALSE computation over `bytes` from register value `crc`
/// (start with [`INIT`]).
#[inline]
pub fn update(mut crc: u16, bytes: &[u8]) -> u16 {
    for &b in bytes {
        crc = (crc << 8) ^ TABLE[((crc >> 8) as u8 ^ b) as usize];
    }
    crc
}

/// CRC-16/CCITT-FALSE of `bytes`.
#[inline]
pub fn crc16(bytes: &[u8]) -> u16 {
    update(INIT, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-at-a-time reference, straight from the parameter definition.
    fn reference(bytes: &[u8]) -> u16 {
        let mut crc = INIT;
        for &b in bytes {
            crc ^= (b as u16) << 8;
            for _ in 0..8 {
                crc = if crc & 0x8000 != 0 {
                    (crc << 1) ^ POLY
                } else {
                    crc << 1
                };
            }
        }
        crc
    }

    #[test]
    fn catalogue_check_value() {
        assert_eq!(crc16(b"123456789"), CHECK);
        assert_eq!(crc16(b"123456789"), 0x29B1);
        assert_eq!(crc16(b""), INIT);
    }

    #[test]
    fn table_matches_bitwise_reference_and_is_incremental() {
        let data: Vec<u8> = (0..=255u8)
            .chain(0..=255u8)
            .map(|b| b.wrapping_mul(37))
            .collect();
        assert_eq!(crc16(&data), reference(&data));
        let (a, b) = data.split_at(123);
        assert_eq!(update(update(INIT, a), b), crc16(&data));
    }
}
