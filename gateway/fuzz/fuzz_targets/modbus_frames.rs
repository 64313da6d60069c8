//! Arbitrary bytes as the stream of one Modbus/TCP connection, through the server's own path:
//! [`framing::split_frame`] (how a connection cuts its stream into frames) and
//! [`server::answer_frame`] (decoding, `Handler::handle` against a real process image and
//! register map of a shipped configuration, encoding).
//!
//! The first byte chooses the setting: bit 0 the configuration (`config/demo.toml`: free axes,
//! an arm group and a heater on two buses; `config/gateway-cell.toml`: a group and a heater),
//! bit 1 `word_order = "low_first"` (through the environment override), bit 2 a read-only
//! handler, bits 3 and 4 the even and odd axes online, bit 5 the heaters online. The rest is
//! the stream.
//!
//! Checked for every whole frame, besides "no panic":
//! - exactly one answer, a well-formed MBAP frame echoing the transaction and unit id;
//! - the answer is the response of the request's function (function code, byte count and
//!   quantity or echo as the specification gives them, for a request well-formed by an
//!   independent decoding here), or an exception (function | 0x80) with one of the codes the
//!   gateway uses; never 04 (it would mean an answer the server cannot encode); functions the
//!   gateway does not serve, and writes to a read-only listener, are exception 01;
//! - an exception, or a read, leaves the command image as it was (a write is all or nothing);
//! - after a committed write, every holding register it covers reads back the value written
//!   (a float limit written as -0.0 reads back as 0.0, which the map documents as "0 =
//!   configured limit"), every other holding register is unchanged, and the read part of a
//!   function 23 is the registers as they are after its write.
//!
//! The stream ends at a header that cannot start a frame (the server closes the connection)
//! or with an incomplete frame (the peer closed within a request): neither is answered.
#![no_main]
use std::collections::HashMap;
use std::sync::{Arc, OnceLock};

use libfuzzer_sys::fuzz_target;
use linegate::image::{
    heater_status_bits, status_bits, CommandImage, ProcessImage, StatusSnapshot,
};
use linegate::modbus::framing::{self, Header, MBAP_LEN};
use linegate::modbus::map::{Register, RegisterMap, Table, ValueType};
use linegate::modbus::server::{answer_frame, FrameOutcome, Handler};
use linegate::settings::Settings;

const CONFIGS: [(&str, &str); 2] = [
    ("demo.toml", include_str!("../../../config/demo.toml")),
    (
        "gateway-cell.toml",
        include_str!("../../../config/gateway-cell.toml"),
    ),
];

/// A configuration's register map and the size of its image.
struct Setup {
    map: Arc<RegisterMap>,
    axes: usize,
    groups: usize,
    heaters: usize,
    buses: usize,
}

fn setup(config: usize, low_first: bool) -> &'static Setup {
    static SETUPS: OnceLock<Vec<Setup>> = OnceLock::new();
    let all = SETUPS.get_or_init(|| {
        let mut v = Vec::new();
        for (name, text) in CONFIGS {
            for low in [false, true] {
                let env: HashMap<String, String> = if low {
                    [("LINEGATE__MODBUS__WORD_ORDER".into(), "low_first".into())].into()
                } else {
                    HashMap::new()
                };
                let s = Settings::from_toml_str(text, name, Some(env))
                    .unwrap_or_else(|e| panic!("{name}: {e}"));
                let total = |f: fn(&linegate::settings::BusSettings) -> usize| -> usize {
                    s.buses.iter().map(f).sum()
                };
                v.push(Setup {
                    map: Arc::new(RegisterMap::new(&s)),
                    axes: total(|b| b.axes.len()),
                    groups: total(|b| b.groups.len()),
                    heaters: total(|b| b.heaters.len()),
                    buses: s.buses.len(),
                });
            }
        }
        v
    });
    &all[2 * config + usize::from(low_first)]
}

fn word(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

/// A request as this target reads it, independently of `framing::decode_request`.
#[derive(Debug)]
enum Req {
    Read(Table, u16, u16),
    Write(u16, Vec<u16>),
    ReadWrite(u16, u16, u16, Vec<u16>),
    /// Not a well-formed request of a served function.
    Other,
}

fn parse(pdu: &[u8]) -> Req {
    let words = |b: &[u8]| -> Vec<u16> { b.chunks(2).map(|c| word(c, 0)).collect() };
    match pdu {
        [3 | 4, ..] if pdu.len() == 5 => {
            let t = if pdu[0] == 3 {
                Table::Holding
            } else {
                Table::Input
            };
            Req::Read(t, word(pdu, 1), word(pdu, 3))
        }
        [6, ..] if pdu.len() == 5 => Req::Write(word(pdu, 1), vec![word(pdu, 3)]),
        [16, ..]
            if pdu.len() >= 6
                && usize::from(pdu[5]) == 2 * usize::from(word(pdu, 3))
                && pdu.len() == 6 + usize::from(pdu[5]) =>
        {
            Req::Write(word(pdu, 1), words(&pdu[6..]))
        }
        [23, ..]
            if pdu.len() >= 10
                && usize::from(pdu[9]) == 2 * usize::from(word(pdu, 7))
                && pdu.len() == 10 + usize::from(pdu[9]) =>
        {
            Req::ReadWrite(word(pdu, 1), word(pdu, 3), word(pdu, 5), words(&pdu[10..]))
        }
        _ => Req::Other,
    }
}

/// The words of every holding register, as the map reads them.
fn holding(map: &RegisterMap, status: &StatusSnapshot, cmds: &CommandImage) -> Vec<Vec<u16>> {
    holding_regs(map)
        .map(|r| {
            map.read(Table::Holding, r.address, r.ty.count(), status, cmds)
                .expect("a holding register reads")
        })
        .collect()
}

fn holding_regs(map: &RegisterMap) -> impl Iterator<Item = &Register> {
    map.registers().iter().filter(|r| r.table == Table::Holding)
}

/// Whether `read` is what a write of `written` leaves in register `r`.
fn reads_back(r: &Register, written: &[u16], read: &[u16], low_first: bool) -> bool {
    if written == read {
        return true;
    }
    if r.ty != ValueType::F32 {
        return false;
    }
    let bits = |w: &[u16]| {
        let (hi, lo) = if low_first {
            (w[1], w[0])
        } else {
            (w[0], w[1])
        };
        f32::from_bits((u32::from(hi) << 16) | u32::from(lo))
    };
    // -0.0 is stored as the 0 it means.
    bits(written) == 0.0 && bits(read).to_bits() == 0
}

/// Exception codes the gateway answers with: 01, 02, 03, 0B (04 only if a response cannot be
/// encoded, which is a bug).
const CODES: [u8; 4] = [1, 2, 3, 0x0B];

fn snapshot(image: &ProcessImage) -> String {
    // Debug text, so that a NaN compares equal to itself.
    format!("{:?}", image.commands())
}

fuzz_target!(|data: &[u8]| {
    let Some((&opts, mut stream)) = data.split_first() else {
        return;
    };
    let low_first = opts & 2 != 0;
    let read_only = opts & 4 != 0;
    let s = setup(usize::from(opts & 1), low_first);
    let image = ProcessImage::with_units(s.axes, s.groups, s.heaters, s.buses);
    image.update_status(|st| {
        for (i, a) in st.axes.iter_mut().enumerate() {
            if opts & (8 << (i % 2)) != 0 {
                a.status |= status_bits::BUS_OK;
            }
        }
        for h in st.heaters.iter_mut() {
            if opts & 0x20 != 0 {
                h.status |= heater_status_bits::BUS_OK;
            }
        }
    });
    let map = &s.map;
    let handler = Handler::new(image.clone(), map.clone(), read_only);
    let mut out = Vec::new();
    while let Ok(Some(hdr)) = framing::split_frame(stream) {
        let len = hdr.frame_len();
        let pdu = &stream[MBAP_LEN..len];
        let status = image.status();
        let before_cmds = snapshot(&image);
        // The registers, for the writes of the served functions (a read or a refusal is
        // checked on the whole command image).
        let writes = matches!(pdu[0], 6 | 16 | 23);
        let before = if writes {
            holding(map, &status, &image.commands())
        } else {
            Vec::new()
        };
        out.clear();
        let done = answer_frame(&handler, &hdr, stream, &mut out);
        check(&hdr, pdu, &out, &done);
        let after_cmds = snapshot(&image);
        let after = if writes {
            holding(map, &status, &image.commands())
        } else {
            Vec::new()
        };
        let fc = pdu[0];
        let resp = &out[MBAP_LEN..];
        let req = parse(pdu);
        if let Some(code) = done.exception {
            assert_eq!(resp, [fc | 0x80, u8::from(code)], "exception frame");
            assert!(
                CODES.contains(&resp[1]),
                "exception {:02X} to {pdu:02X?}",
                resp[1]
            );
            assert!(!done.committed_write);
            assert_eq!(
                before_cmds, after_cmds,
                "{pdu:02X?} refused with {code:?} changed the image"
            );
            if !matches!(fc, 3 | 4 | 6 | 16 | 23) || (read_only && framing::is_write(fc)) {
                assert_eq!(resp[1], 1, "function {fc} is not served here");
            }
        } else {
            assert!(
                !read_only || !framing::is_write(fc),
                "a read-only handler wrote"
            );
            match req {
                Req::Other => panic!("{pdu:02X?} is not a request, yet answered {resp:02X?}"),
                Req::Read(table, addr, qty) => {
                    assert!((1..=125).contains(&qty));
                    assert_eq!(resp.len(), 2 + 2 * usize::from(qty), "{resp:02X?}");
                    assert_eq!((resp[0], usize::from(resp[1])), (fc, 2 * usize::from(qty)));
                    let words = map
                        .read(table, addr, qty, &status, &image.commands())
                        .expect("the range answered is readable");
                    let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_be_bytes()).collect();
                    assert_eq!(&resp[2..], bytes);
                    assert_eq!(before_cmds, after_cmds, "a read changed the image");
                    assert!(!done.committed_write);
                }
                Req::Write(addr, ref words) => {
                    assert!((1..=123).contains(&words.len()));
                    if fc == 6 {
                        assert_eq!(resp, pdu, "function 6 echoes its request");
                    } else {
                        let mut echo = vec![16];
                        echo.extend_from_slice(&addr.to_be_bytes());
                        echo.extend_from_slice(&(words.len() as u16).to_be_bytes());
                        assert_eq!(resp, echo, "function 16 echoes address and quantity");
                    }
                    written(map, addr, words, &before, &after, low_first, &done);
                }
                Req::ReadWrite(raddr, rqty, waddr, ref words) => {
                    assert!((1..=125).contains(&rqty) && (1..=121).contains(&words.len()));
                    assert_eq!(resp.len(), 2 + 2 * usize::from(rqty), "{resp:02X?}");
                    assert_eq!((resp[0], usize::from(resp[1])), (23, 2 * usize::from(rqty)));
                    written(map, waddr, words, &before, &after, low_first, &done);
                    let now = map
                        .read(Table::Holding, raddr, rqty, &status, &image.commands())
                        .expect("the range answered is readable");
                    let bytes: Vec<u8> = now.iter().flat_map(|w| w.to_be_bytes()).collect();
                    assert_eq!(&resp[2..], bytes, "function 23 reads after its write");
                }
            }
        }
        stream = &stream[len..];
    }
});

/// The answer in `out` is one MBAP frame answering `hdr`, of at least a function and a byte.
fn check(hdr: &Header, pdu: &[u8], out: &[u8], done: &FrameOutcome) {
    assert!(out.len() >= MBAP_LEN + 2, "answer {out:02X?}");
    assert!(
        out.len() <= MBAP_LEN + framing::MAX_PDU,
        "answer {out:02X?}"
    );
    let answer = Header::parse(out[..MBAP_LEN].try_into().unwrap());
    assert_eq!(answer.transaction, hdr.transaction);
    assert_eq!(answer.protocol, 0);
    assert_eq!(answer.unit, hdr.unit);
    assert_eq!(answer.frame_len(), out.len(), "one frame: {out:02X?}");
    assert_eq!(done.function, pdu[0]);
}

/// After a committed write of `words` from `addr`: the registers it covers read back what was
/// written, the others are unchanged.
fn written(
    map: &RegisterMap,
    addr: u16,
    words: &[u16],
    before: &[Vec<u16>],
    after: &[Vec<u16>],
    low_first: bool,
    done: &FrameOutcome,
) {
    assert!(done.committed_write);
    let end = u32::from(addr) + words.len() as u32;
    let mut covered = 0;
    for ((r, b), a) in holding_regs(map).zip(before).zip(after) {
        let (ra, rb) = (
            u32::from(r.address),
            u32::from(r.address) + u32::from(r.ty.count()),
        );
        if rb <= u32::from(addr) || ra >= end {
            assert_eq!(b, a, "{} changed by a write of {addr}..{end}", r.name);
            continue;
        }
        assert!(
            ra >= u32::from(addr) && rb <= end,
            "{} written in part",
            r.name
        );
        let off = (ra - u32::from(addr)) as usize;
        let w = &words[off..off + usize::from(r.ty.count())];
        assert!(
            reads_back(r, w, a, low_first),
            "{} written {w:04X?} reads back {a:04X?}",
            r.name
        );
        covered += usize::from(r.ty.count());
    }
    assert_eq!(
        covered,
        words.len(),
        "a committed write covers mapped registers only"
    );
}
