//! The SDO client (CiA 301 §7.2.4.3): the master side of one server's default SDO.
//! One transfer at a time, as the protocol allows per SDO channel.
//!
//! Calling contract: see the [module docs](super). Start a transfer with
//! [`upload`](SdoClient::upload), [`download`](SdoClient::download),
//! [`block_upload`](SdoClient::block_upload) or [`block_download`](SdoClient::block_download);
//! its outcome arrives as exactly one [`SdoClientEvent`].

use super::crc::crc16;
use super::{
    abort_frame, cs, initiate, multiplexer, payload, segment, AbortOrigin, ReceivedAbort,
    SdoAbortCode, MAX_BLOCK_SIZE,
};
use crate::frame::CanFrame;
use crate::node_id::{function, NodeId};
use crate::time::Instant;
use core::time::Duration;
use std::collections::VecDeque;
use thiserror::Error;

/// The outcome of a transfer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoClientEvent {
    /// An upload (read) completed.
    Uploaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The data in transfer syntax.
        data: Vec<u8>,
    },
    /// A download (write) completed.
    Downloaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// The transfer was aborted, by the server or by this client (e.g. on timeout, 0504 0000h).
    Aborted {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The abort code.
        code: ReceivedAbort,
        /// Who aborted.
        origin: AbortOrigin,
    },
}

/// Why a transfer could not be started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum SdoClientError {
    /// Another transfer is in progress on this SDO channel.
    #[error("an SDO transfer is already in progress")]
    Busy,
    /// The data does not fit the 32-bit size field.
    #[error("data too long for an SDO transfer")]
    TooLong,
}

#[derive(Debug)]
enum State {
    Idle,
    /// Initiate download sent.
    DownloadInit {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        expedited: bool,
    },
    /// Download segment sent.
    DownloadSegment {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        pos: usize,
        toggle: bool,
        last: bool,
    },
    /// Initiate upload sent.
    UploadInit {
        index: u16,
        sub: u8,
    },
    /// Upload segment request sent.
    UploadSegment {
        index: u16,
        sub: u8,
        buf: Vec<u8>,
        size: Option<usize>,
        toggle: bool,
    },
    /// Initiate block download sent.
    BlockDownloadInit {
        index: u16,
        sub: u8,
        data: Vec<u8>,
    },
    /// A sub-block was sent, waiting for its acknowledgement.
    BlockDownload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        block_start: usize,
        sent: u8,
        crc: bool,
    },
    /// End block download sent.
    BlockDownloadEnd {
        index: u16,
        sub: u8,
    },
    /// Initiate block upload sent.
    BlockUploadInit {
        index: u16,
        sub: u8,
    },
    /// Receiving sub-blocks.
    BlockUpload {
        index: u16,
        sub: u8,
        buf: Vec<u8>,
        size: Option<usize>,
        last_seq: u8,
        finished: bool,
        crc: bool,
    },
}

/// The client of one SDO channel.
#[derive(Debug)]
pub struct SdoClient {
    tx_cob: u16,
    rx_cob: u16,
    timeout: Duration,
    state: State,
    deadline: Option<Instant>,
    tx: VecDeque<CanFrame>,
    events: VecDeque<SdoClientEvent>,
}

impl SdoClient {
    /// The client of `server`'s default SDO (600h/580h + node-ID).
    pub fn new(server: NodeId, timeout: Duration) -> Self {
        Self::with_cob_ids(
            function::SDO_RX + u16::from(server.raw()),
            function::SDO_TX + u16::from(server.raw()),
            timeout,
        )
    }

    /// A client on explicit COB-IDs (client-to-server, server-to-client).
    pub fn with_cob_ids(tx_cob: u16, rx_cob: u16, timeout: Duration) -> Self {
        SdoClient {
            tx_cob: tx_cob & 0x7FF,
            rx_cob: rx_cob & 0x7FF,
            timeout,
            state: State::Idle,
            deadline: None,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    /// Whether a transfer is in progress.
    pub fn is_busy(&self) -> bool {
        !matches!(self.state, State::Idle)
    }

    /// Next frame to send.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    /// Next event.
    pub fn poll_event(&mut self) -> Option<SdoClientEvent> {
        self.events.pop_front()
    }

    /// When [`handle_timeout`](Self::handle_timeout) is due.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.deadline
    }

    /// Aborts the transfer with 0504 0000h once the server has been silent past the timeout.
    pub fn handle_timeout(&mut self, now: Instant) {
        if self.deadline.is_some_and(|d| now >= d) {
            self.abort(SdoAbortCode::ProtocolTimedOut);
        }
    }

    /// Aborts the transfer in progress with `code` (no-op when idle).
    pub fn abort(&mut self, code: SdoAbortCode) {
        if !self.is_busy() {
            return;
        }
        let (index, sub) = self.current();
        self.tx
            .push_back(abort_frame(self.tx_cob, index, sub, code.code()));
        self.fail(index, sub, ReceivedAbort::Known(code), AbortOrigin::Local);
    }

    fn fail(&mut self, index: u16, sub: u8, code: ReceivedAbort, origin: AbortOrigin) {
        self.events.push_back(SdoClientEvent::Aborted {
            index,
            sub,
            code,
            origin,
        });
        self.state = State::Idle;
        self.deadline = None;
    }

    fn local_abort(&mut self, code: SdoAbortCode) {
        self.abort(code)
    }

    fn done(&mut self, ev: SdoClientEvent) {
        self.events.push_back(ev);
        self.state = State::Idle;
        self.deadline = None;
    }

    fn current(&self) -> (u16, u8) {
        match &self.state {
            State::Idle => (0, 0),
            State::DownloadInit { index, sub, .. }
            | State::DownloadSegment { index, sub, .. }
            | State::UploadInit { index, sub }
            | State::UploadSegment { index, sub, .. }
            | State::BlockDownloadInit { index, sub, .. }
            | State::BlockDownload { index, sub, .. }
            | State::BlockDownloadEnd { index, sub }
            | State::BlockUploadInit { index, sub }
            | State::BlockUpload { index, sub, .. } => (*index, *sub),
        }
    }

    fn start(&mut self, now: Instant) -> Result<(), SdoClientError> {
        if self.is_busy() {
            return Err(SdoClientError::Busy);
        }
        self.deadline = Some(now + self.timeout);
        Ok(())
    }

    /// Reads `index`/`sub` (expedited or segmented, as the server chooses; §7.2.4.3.5-7).
    pub fn upload(&mut self, now: Instant, index: u16, sub: u8) -> Result<(), SdoClientError> {
        self.start(now)?;
        self.tx
            .push_back(initiate(self.tx_cob, 0x40, index, sub, [0; 4]));
        self.state = State::UploadInit { index, sub };
        Ok(())
    }

    /// Writes `data` to `index`/`sub`: expedited up to 4 bytes, else segmented (§7.2.4.3.3-4).
    pub fn download(
        &mut self,
        now: Instant,
        index: u16,
        sub: u8,
        data: Vec<u8>,
    ) -> Result<(), SdoClientError> {
        let size = u32::try_from(data.len()).map_err(|_| SdoClientError::TooLong)?;
        self.start(now)?;
        let expedited = (1..=4).contains(&data.len());
        if expedited {
            let n = (4 - data.len()) as u8;
            let mut d = [0u8; 4];
            d[..data.len()].copy_from_slice(&data);
            self.tx
                .push_back(initiate(self.tx_cob, 0x23 | (n << 2), index, sub, d));
        } else {
            self.tx
                .push_back(initiate(self.tx_cob, 0x21, index, sub, size.to_le_bytes()));
        }
        self.state = State::DownloadInit {
            index,
            sub,
            data,
            expedited,
        };
        Ok(())
    }

    /// Reads `index`/`sub` with the block protocol and CRC (§7.2.4.3.13-15).
    pub fn block_upload(
        &mut self,
        now: Instant,
        index: u16,
        sub: u8,
    ) -> Result<(), SdoClientError> {
        self.start(now)?;
        // ccs=5, cc=1, cs=0; blksize; pst=0 (no protocol switch).
        self.tx.push_back(initiate(
            self.tx_cob,
            0xA4,
            index,
            sub,
            [MAX_BLOCK_SIZE, 0, 0, 0],
        ));
        self.state = State::BlockUploadInit { index, sub };
        Ok(())
    }

    /// Writes `data` to `index`/`sub` with the block protocol and CRC (§7.2.4.3.9-12).
    pub fn block_download(
        &mut self,
        now: Instant,
        index: u16,
        sub: u8,
        data: Vec<u8>,
    ) -> Result<(), SdoClientError> {
        let size = u32::try_from(data.len()).map_err(|_| SdoClientError::TooLong)?;
        self.start(now)?;
        // ccs=6, cc=1, s=1, cs=0.
        self.tx
            .push_back(initiate(self.tx_cob, 0xC6, index, sub, size.to_le_bytes()));
        self.state = State::BlockDownloadInit { index, sub, data };
        Ok(())
    }

    /// Handles a frame from the server; frames of other COB-IDs are ignored.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        if frame.std_id() != Some(self.rx_cob) || frame.is_remote() || !self.is_busy() {
            return;
        }
        let b = payload(frame);
        self.deadline = Some(now + self.timeout);
        if b[0] == cs::ABORT {
            let (index, sub) = self.current();
            let code = ReceivedAbort::from_code(u32::from_le_bytes([b[4], b[5], b[6], b[7]]));
            self.fail(index, sub, code, AbortOrigin::Remote);
            return;
        }
        if let State::BlockUpload {
            finished: false, ..
        } = self.state
        {
            self.block_upload_segment(&b);
            return;
        }
        let scs = b[0] >> 5;
        let state = core::mem::replace(&mut self.state, State::Idle);
        match (scs, state) {
            (
                cs::SCS_INIT_DOWNLOAD,
                State::DownloadInit {
                    index,
                    sub,
                    data,
                    expedited,
                },
            ) if multiplexer(&b) == (index, sub) => {
                if expedited {
                    self.done(SdoClientEvent::Downloaded { index, sub });
                } else {
                    self.state = State::DownloadSegment {
                        index,
                        sub,
                        data,
                        pos: 0,
                        toggle: false,
                        last: false,
                    };
                    self.send_download_segment();
                }
            }
            (
                cs::SCS_DOWNLOAD_SEGMENT,
                State::DownloadSegment {
                    index,
                    sub,
                    data,
                    pos,
                    toggle,
                    last,
                },
            ) => {
                let t = b[0] & 0x10 != 0;
                // The response carries the toggle of the segment it confirms.
                if t != toggle {
                    self.state = State::DownloadSegment {
                        index,
                        sub,
                        data,
                        pos,
                        toggle,
                        last,
                    };
                    self.local_abort(SdoAbortCode::ToggleBitNotAlternated);
                } else if last {
                    self.done(SdoClientEvent::Downloaded { index, sub });
                } else {
                    self.state = State::DownloadSegment {
                        index,
                        sub,
                        data,
                        pos,
                        toggle,
                        last,
                    };
                    self.send_download_segment();
                }
            }
            (cs::SCS_INIT_UPLOAD, State::UploadInit { index, sub })
                if multiplexer(&b) == (index, sub) =>
            {
                let e = b[0] & 0x02 != 0;
                let s = b[0] & 0x01 != 0;
                if e {
                    let n = if s {
                        usize::from((b[0] >> 2) & 0x03)
                    } else {
                        0
                    };
                    self.done(SdoClientEvent::Uploaded {
                        index,
                        sub,
                        data: b[4..8 - n].to_vec(),
                    });
                } else {
                    let size = s.then(|| u32::from_le_bytes([b[4], b[5], b[6], b[7]]) as usize);
                    self.tx.push_back(segment(self.tx_cob, 0x60, &[]));
                    self.state = State::UploadSegment {
                        index,
                        sub,
                        buf: Vec::new(),
                        size,
                        toggle: false,
                    };
                }
            }
            (
                cs::SCS_UPLOAD_SEGMENT,
                State::UploadSegment {
                    index,
                    sub,
                    mut buf,
                    size,
                    toggle,
                },
            ) => {
                let t = b[0] & 0x10 != 0;
                let n = usize::from((b[0] >> 1) & 0x07);
                let last = b[0] & 0x01 != 0;
                self.state = State::UploadSegment {
                    index,
                    sub,
                    buf: Vec::new(),
                    size,
                    toggle,
                };
                if t != toggle {
                    self.local_abort(SdoAbortCode::ToggleBitNotAlternated);
                    return;
                }
                buf.extend_from_slice(&b[1..8 - n]);
                if size.is_some_and(|s| buf.len() > s) || buf.len() > MAX_TRANSFER {
                    self.local_abort(SdoAbortCode::LengthMismatch);
                    return;
                }
                if last {
                    if size.is_some_and(|s| buf.len() != s) {
                        self.local_abort(SdoAbortCode::LengthMismatch);
                        return;
                    }
                    self.done(SdoClientEvent::Uploaded {
                        index,
                        sub,
                        data: buf,
                    });
                } else {
                    let toggle = !toggle;
                    self.tx.push_back(segment(
                        self.tx_cob,
                        0x60 | if toggle { 0x10 } else { 0 },
                        &[],
                    ));
                    self.state = State::UploadSegment {
                        index,
                        sub,
                        buf,
                        size,
                        toggle,
                    };
                }
            }
            (cs::SCS_BLOCK_DOWNLOAD, State::BlockDownloadInit { index, sub, data })
                if b[0] & 0x03 == 0 && multiplexer(&b) == (index, sub) =>
            {
                let crc = b[0] & 0x04 != 0;
                let blksize = b[4];
                self.state = State::BlockDownload {
                    index,
                    sub,
                    data,
                    block_start: 0,
                    sent: 0,
                    crc,
                };
                if blksize == 0 || blksize > 127 {
                    self.local_abort(SdoAbortCode::InvalidBlockSize);
                    return;
                }
                self.send_sub_block(blksize);
            }
            (
                cs::SCS_BLOCK_DOWNLOAD,
                State::BlockDownload {
                    index,
                    sub,
                    data,
                    block_start,
                    sent,
                    crc,
                },
            ) if b[0] & 0x03 == 0x02 => {
                let ackseq = b[1];
                let blksize = b[2];
                let block_start = (block_start + 7 * usize::from(ackseq.min(sent))).min(data.len());
                let all = block_start >= data.len() && (ackseq > 0 || !data.is_empty());
                self.state = State::BlockDownload {
                    index,
                    sub,
                    data,
                    block_start,
                    sent: 0,
                    crc,
                };
                if ackseq > sent {
                    self.local_abort(SdoAbortCode::InvalidSequenceNumber);
                } else if all {
                    let State::BlockDownload { data, crc, .. } =
                        core::mem::replace(&mut self.state, State::Idle)
                    else {
                        return;
                    };
                    let rem = data.len() % 7;
                    let n = if data.is_empty() {
                        7
                    } else if rem == 0 {
                        0
                    } else {
                        7 - rem
                    } as u8;
                    let c = if crc { crc16(0, &data) } else { 0 }.to_le_bytes();
                    self.tx
                        .push_back(segment(self.tx_cob, 0xC1 | (n << 2), &[c[0], c[1]]));
                    self.state = State::BlockDownloadEnd { index, sub };
                } else if blksize == 0 || blksize > 127 {
                    self.local_abort(SdoAbortCode::InvalidBlockSize);
                } else {
                    self.send_sub_block(blksize);
                }
            }
            (cs::SCS_BLOCK_DOWNLOAD, State::BlockDownloadEnd { index, sub })
                if b[0] & 0x03 == 0x01 =>
            {
                self.done(SdoClientEvent::Downloaded { index, sub });
            }
            (cs::SCS_BLOCK_UPLOAD, State::BlockUploadInit { index, sub })
                if b[0] & 0x01 == 0 && multiplexer(&b) == (index, sub) =>
            {
                let crc = b[0] & 0x04 != 0;
                let size = (b[0] & 0x02 != 0)
                    .then(|| u32::from_le_bytes([b[4], b[5], b[6], b[7]]) as usize);
                // Start upload (cs=3).
                self.tx.push_back(segment(self.tx_cob, 0xA3, &[]));
                self.state = State::BlockUpload {
                    index,
                    sub,
                    buf: Vec::new(),
                    size,
                    last_seq: 0,
                    finished: false,
                    crc,
                };
            }
            (cs::SCS_INIT_UPLOAD, State::BlockUploadInit { index, sub }) => {
                // The server switched to the normal upload protocol (§7.2.4.3.13).
                self.state = State::UploadInit { index, sub };
                let f = CanFrame::std(self.rx_cob, &b);
                self.handle_frame(now, &f);
            }
            (
                cs::SCS_BLOCK_UPLOAD,
                State::BlockUpload {
                    index,
                    sub,
                    mut buf,
                    size,
                    finished: true,
                    crc,
                    ..
                },
            ) if b[0] & 0x03 == 0x01 => {
                let n = usize::from((b[0] >> 2) & 0x07);
                buf.truncate(buf.len().saturating_sub(n));
                self.state = State::BlockUploadInit { index, sub };
                if size.is_some_and(|s| s != buf.len()) {
                    self.local_abort(SdoAbortCode::LengthMismatch);
                } else if crc && crc16(0, &buf) != u16::from_le_bytes([b[1], b[2]]) {
                    self.local_abort(SdoAbortCode::CrcError);
                } else {
                    self.tx.push_back(segment(self.tx_cob, 0xA1, &[]));
                    self.done(SdoClientEvent::Uploaded {
                        index,
                        sub,
                        data: buf,
                    });
                }
            }
            (_, state) => {
                self.state = state;
                self.local_abort(SdoAbortCode::InvalidCommandSpecifier);
            }
        }
    }

    fn block_upload_segment(&mut self, b: &[u8; 8]) {
        let State::BlockUpload {
            buf,
            last_seq,
            finished,
            ..
        } = &mut self.state
        else {
            return;
        };
        let seq = b[0] & 0x7F;
        let last = b[0] & 0x80 != 0;
        if seq == 0 || seq > MAX_BLOCK_SIZE {
            self.local_abort(SdoAbortCode::InvalidSequenceNumber);
            return;
        }
        if seq == *last_seq + 1 {
            if buf.len() + 7 > MAX_TRANSFER {
                self.local_abort(SdoAbortCode::OutOfMemory);
                return;
            }
            buf.extend_from_slice(&b[1..8]);
            *last_seq = seq;
            *finished = last;
        }
        if seq == MAX_BLOCK_SIZE || last {
            let ack = *last_seq;
            *last_seq = 0;
            self.tx
                .push_back(segment(self.tx_cob, 0xA2, &[ack, MAX_BLOCK_SIZE]));
        }
    }

    fn send_download_segment(&mut self) {
        let State::DownloadSegment {
            data,
            pos,
            toggle,
            last,
            ..
        } = &mut self.state
        else {
            return;
        };
        // `toggle` holds the toggle of the next segment; flip it after sending.
        let t = if *pos == 0 && !*last { false } else { !*toggle };
        let end = (*pos + 7).min(data.len());
        let chunk = &data[*pos..end];
        let is_last = end >= data.len();
        let n = (7 - chunk.len()) as u8;
        let cmd = (if t { 0x10 } else { 0 }) | (n << 1) | u8::from(is_last);
        let f = segment(self.tx_cob, cmd, chunk);
        *pos = end;
        *toggle = t;
        *last = is_last;
        self.tx.push_back(f);
    }

    fn send_sub_block(&mut self, blksize: u8) {
        let State::BlockDownload {
            data,
            block_start,
            sent,
            ..
        } = &mut self.state
        else {
            return;
        };
        let mut pos = *block_start;
        let mut frames = Vec::new();
        for seq in 1..=blksize {
            let end = (pos + 7).min(data.len());
            let last = end >= data.len();
            frames.push(segment(
                self.tx_cob,
                seq | if last { 0x80 } else { 0 },
                &data[pos..end],
            ));
            pos = end;
            *sent = seq;
            if last {
                break;
            }
        }
        self.tx.extend(frames);
    }
}

/// Largest upload this client buffers.
const MAX_TRANSFER: usize = 1 << 24;
