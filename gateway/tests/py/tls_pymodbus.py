#!/usr/bin/env python3
"""pymodbus' Modbus/TCP Security client (a third-party implementation) against linegate's TLS
listener, for gateway/tests/modbus_tls.rs.

    tls_pymodbus.py HOST PORT CA_PEM [--cert CERT_PEM --key KEY_PEM]

The client (AsyncModbusTlsClient) has its own ssl.SSLContext(PROTOCOL_TLS_CLIENT): verify_mode
CERT_REQUIRED, host name checked, the test CA loaded, and the client certificate chain if given.
(Not the synchronous ModbusTlsClient: pymodbus 3.16.1 wraps its socket without
server_hostname, which an SSLContext that checks host names refuses.) It reads input
registers 0..1, then writes 0x2A5A to holding 0 (gateway.watchdog, function 6), and prints one
JSON line: {"connected": bool, "tls": version or null, "read": "ok" | why not,
"write": "ok" | "exception N" | why not}. The verdict is the Rust test's; the exit status is
0 unless the script itself is broken.
"""
import argparse
import asyncio
import json
import ssl

from pymodbus.client import AsyncModbusTlsClient
from pymodbus.pdu import ExceptionResponse


async def outcome(call):
    try:
        rr = await call()
    except Exception as e:  # pymodbus raises on a closed connection
        return f"error: {type(e).__name__}: {e}"
    if isinstance(rr, ExceptionResponse):
        return f"exception {rr.exception_code}"
    if rr.isError():
        return f"error: {rr}"
    return "ok"


async def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("host")
    ap.add_argument("port", type=int)
    ap.add_argument("ca")
    ap.add_argument("--cert")
    ap.add_argument("--key")
    ap.add_argument(
        "--max-tls-1-1",
        action="store_true",
        help="offer TLS 1.0 and 1.1 only (OpenSSL's security level 0, so it may send them)",
    )
    a = ap.parse_args()

    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.verify_mode = ssl.CERT_REQUIRED
    ctx.check_hostname = True
    if a.max_tls_1_1:
        ctx.set_ciphers("DEFAULT:@SECLEVEL=0")
        ctx.minimum_version = ssl.TLSVersion.TLSv1
        ctx.maximum_version = ssl.TLSVersion.TLSv1_1
    else:
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.load_verify_locations(cafile=a.ca)
    if a.cert:
        ctx.load_cert_chain(certfile=a.cert, keyfile=a.key)

    client = AsyncModbusTlsClient(
        a.host, port=a.port, sslctx=ctx, timeout=3, retries=0, reconnect_delay=0
    )
    result = {"connected": False, "tls": None, "read": "not tried", "write": "not tried"}
    try:
        result["connected"] = bool(await client.connect())
        transport = client.ctx.transport if client.ctx else None
        if transport is not None:
            sslobj = transport.get_extra_info("ssl_object")
            result["tls"] = sslobj.version() if sslobj else None
        if result["connected"]:
            result["read"] = await outcome(lambda: client.read_input_registers(0, count=2))
            result["write"] = await outcome(lambda: client.write_register(0, 0x2A5A))
    except Exception as e:
        result["connected"] = f"error: {type(e).__name__}: {e}"
    finally:
        client.close()
    print(json.dumps(result))


if __name__ == "__main__":
    asyncio.run(main())
