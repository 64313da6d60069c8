//! Helpers shared by the gateway's integration tests (each test file that needs them has
//! `mod common;`).
#![allow(dead_code)]

/// Modbus PDUs built and checked by hand, from the specification's layout, for the raw clients
/// of the server tests (not tokio-modbus' codec: the tests judge the server with it).
pub mod pdu {
    /// Read registers: function `fc` (3 holding, 4 input), `qty` from `addr`.
    pub fn read(fc: u8, addr: u16, qty: u16) -> Vec<u8> {
        let mut pdu = vec![fc];
        pdu.extend_from_slice(&addr.to_be_bytes());
        pdu.extend_from_slice(&qty.to_be_bytes());
        pdu
    }

    /// The words of a read's response, or its exception code.
    pub fn read_response(fc: u8, resp: &[u8]) -> Result<Vec<u16>, u8> {
        if resp[0] == fc | 0x80 {
            return Err(resp[1]);
        }
        assert_eq!(resp[0], fc);
        Ok(resp[2..]
            .chunks(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect())
    }

    /// Write multiple registers (function 16) from `addr`.
    pub fn write(addr: u16, words: &[u16]) -> Vec<u8> {
        let mut pdu = vec![16];
        pdu.extend_from_slice(&addr.to_be_bytes());
        pdu.extend_from_slice(&(words.len() as u16).to_be_bytes());
        pdu.push((words.len() * 2) as u8);
        for w in words {
            pdu.extend_from_slice(&w.to_be_bytes());
        }
        pdu
    }

    /// Ok if the response to the write `pdu` echoes its address and count, else its exception.
    pub fn write_response(pdu: &[u8], resp: &[u8]) -> Result<(), u8> {
        if resp[0] == 0x90 {
            return Err(resp[1]);
        }
        assert_eq!(&resp[..5], &pdu[..5]);
        Ok(())
    }
}
