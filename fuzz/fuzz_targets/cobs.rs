//! COBS: encode/decode round trip of arbitrary data; decoding arbitrary data never panics.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rims_core::protocol::cobs;

fuzz_target!(|data: &[u8]| {
    let mut enc = vec![0u8; cobs::max_encoded_len(data.len())];
    let n = cobs::encode(data, &mut enc).expect("buffer sized by max_encoded_len");
    assert!(!enc[..n].contains(&0));
    let m = cobs::decode_in_place(&mut enc[..n]).expect("own encoding decodes");
    assert_eq!(&enc[..m], data);
    let mut raw = data.to_vec();
    let _ = cobs::decode_in_place(&mut raw);
});
