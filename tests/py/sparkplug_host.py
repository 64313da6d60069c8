#!/usr/bin/env python3
"""A small Sparkplug B 3.0 host application on pysparkplug + paho-mqtt (third-party decoder and
MQTT client), run by gateway/tests/sparkplug.rs as a child process against linegate's edge node:

    sparkplug_host.py --host 127.0.0.1 --port PORT --group GROUP

Connects (MQTT 3.1.1, clean session, client id linegate-test-host-<pid>), subscribes to
spBv1.0/GROUP/# and reconnects by itself when the broker goes away (0.2 s to 1 s apart). Exits 1
with a message on stderr if it has not connected within 10 s of its start.

Stdout, one JSON object a line, flushed:
  {"event": "connected"}      each time the subscription is acknowledged;
  {"event": "disconnected"}   each time the connection is lost (or closed by quit);
  one line per message received, decoded with pysparkplug:
    {"type": "NBIRTH"|"NDATA"|"NDEATH"|"DBIRTH"|"DDATA"|"DDEATH"|"NCMD"|"DCMD"|"STATE",
     "edge": EDGE, "device": DEVICE or null, "seq": int or null, "timestamp": int ms or null,
     "retain": bool,
     "metrics": [{"name": str, "alias": int or null, "datatype": "DOUBLE", "value": ...}]}
    (NDEATH: metrics holds its bdSeq metric; DDEATH: none; a value is null when is_null;
    bytes as hex strings, datetimes as ms since the epoch, arrays as lists, non-finite floats as
    "NaN"/"Infinity"/"-Infinity")
  or, when a message cannot be decoded, {"type": "error", "topic": TOPIC, "error": REPR}.

Decoding keeps the last NBIRTH of each edge node and the last DBIRTH of each (edge node, device)
(an NBIRTH forgets that node's DBIRTHs; births are kept across reconnections) and passes the
matching birth to NDATA/NCMD (NBIRTH) and DDATA/DCMD (DBIRTH), so that a metric sent by alias
only gets its name and datatype. Errors, besides pysparkplug's own (bad protobuf, missing
timestamp or seq, alias not in the birth): a DATA or CMD metric left without a name (no birth
known), a DATA before any birth of its node/device, a DATA metric whose name is not in the
birth. seq and timestamp are read from the
protobuf as sent (null when absent): pysparkplug 0.6.1's NDeath.decode drops a timestamp that
is there, and DDeath.decode turns absent ones into 0.

Stdin, one command a line; after publishing one (QoS 0, not retained, a pysparkplug NCmd/DCmd
with timestamps, names and datatypes) it prints {"event": "sent", "line": LINE}, or
{"event": "send-failed", "line": LINE, "error": ...} (e.g. while disconnected), or
{"event": "bad-command", "line": LINE, "error": ...}:
  rebirth EDGE                          NCMD Node Control/Rebirth = true (BOOLEAN) to EDGE
  ncmd EDGE NAME TYPE VALUE             NCMD on spBv1.0/GROUP/NCMD/EDGE
  dcmd EDGE DEVICE NAME TYPE VALUE      DCMD on spBv1.0/GROUP/DCMD/EDGE/DEVICE
  quit                                  disconnect and exit 0 (so does the end of stdin)
TYPE is a Sparkplug DataType name (BOOLEAN, INT32, DOUBLE, STRING, ...); VALUE is true/false for
BOOLEAN, an integer (Python syntax, 0x.. allowed) for the integer types and DATETIME (ms), a
number for FLOAT/DOUBLE, hex for BYTES, the text itself for STRING/TEXT/UUID. NAME may contain
spaces (the words between EDGE/DEVICE and TYPE); VALUE may not.
"""
import argparse
import datetime
import json
import math
import os
import sys
import threading

import paho.mqtt.client as mqtt
import pysparkplug as spb
from pysparkplug import _protobuf as spb_protobuf  # the generated sparkplug_b protobuf module

MT = spb.MessageType
CONNECT_TIMEOUT_S = 10.0

_out_lock = threading.Lock()


def emit(obj):
    line = json.dumps(obj, allow_nan=False)
    with _out_lock:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


def jsonable(value):
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).hex()
    if isinstance(value, datetime.datetime):
        return int(value.timestamp() * 1000)
    if isinstance(value, (tuple, list)):
        return [jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    return value


def metric_json(metric):
    return {
        "name": metric.name,
        "alias": metric.alias,
        "datatype": spb.DataType(metric.datatype).name,
        "value": None if metric.is_null else jsonable(metric.value),
    }


class Host:
    def __init__(self, host, port, group):
        self.host, self.port, self.group = host, port, group
        self.nbirths = {}  # edge -> NBirth
        self.dbirths = {}  # (edge, device) -> DBirth
        self.connected = threading.Event()
        self.sub_mid = None
        self.client = mqtt.Client(
            client_id=f"linegate-test-host-{os.getpid()}",
            clean_session=True,
            protocol=mqtt.MQTTv311,
        )
        self.client.reconnect_delay_set(min_delay=0.2, max_delay=1)
        self.client.on_connect = self.on_connect
        self.client.on_subscribe = self.on_subscribe
        self.client.on_disconnect = self.on_disconnect
        self.client.on_message = self.on_message

    # --- MQTT callbacks (paho's network thread) ---

    def on_connect(self, client, _userdata, _flags, rc):
        if rc != 0:
            emit({"event": "connect-refused", "rc": rc, "reason": mqtt.connack_string(rc)})
            return
        _, self.sub_mid = client.subscribe(f"spBv1.0/{self.group}/#", qos=1)

    def on_subscribe(self, _client, _userdata, mid, granted_qos):
        if mid != self.sub_mid:
            return
        if granted_qos and granted_qos[0] == 0x80:
            emit({"event": "subscribe-failed"})
            return
        self.connected.set()
        emit({"event": "connected"})

    def on_disconnect(self, _client, _userdata, _rc):
        emit({"event": "disconnected"})

    def on_message(self, _client, _userdata, msg):
        try:
            emit(self.decode(msg))
        except Exception as exc:  # noqa: BLE001 -- reported, the test asserts there are none
            emit({"type": "error", "topic": msg.topic, "error": repr(exc)})

    # --- decoding ---

    def decode(self, msg):
        topic = spb.Topic.from_str(msg.topic)
        mtype = topic.message_type
        if mtype == MT.STATE:
            state = spb.Message.from_mqtt_message(msg).payload
            return {"type": "STATE", "edge": None, "device": None, "seq": None,
                    "timestamp": state.timestamp, "retain": bool(msg.retain), "metrics": [],
                    "host": topic.sparkplug_host_id, "online": state.online}
        edge, device = topic.edge_node_id, topic.device_id
        if mtype in (MT.NDATA, MT.NCMD):
            birth = self.nbirths.get(edge)
        elif mtype in (MT.DDATA, MT.DCMD):
            birth = self.dbirths.get((edge, device))
        else:
            birth = None
        payload = spb.Message.from_mqtt_message(msg, birth=birth).payload
        raw = spb_protobuf.Payload.FromString(msg.payload)

        if mtype == MT.NDEATH:
            metrics = [payload.bd_seq_metric]
        elif mtype == MT.DDEATH:
            metrics = []
        else:
            metrics = list(payload.metrics)
        if mtype in (MT.NDATA, MT.DDATA, MT.NCMD, MT.DCMD):
            for m in metrics:
                if m.name is None:
                    raise ValueError(
                        f"{mtype} metric with alias {m.alias} has no name and no "
                        f"{'NBIRTH' if mtype in (MT.NDATA, MT.NCMD) else 'DBIRTH'} is known")
                if mtype in (MT.NDATA, MT.DDATA):
                    if birth is None:
                        raise ValueError(f"{mtype} before any birth of its node/device")
                    try:
                        birth.get_dtype(m.name)
                    except KeyError:
                        raise ValueError(f"{mtype} metric {m.name!r} is not in the birth") from None

        if mtype == MT.NBIRTH:
            self.nbirths[edge] = payload
            for key in [k for k in self.dbirths if k[0] == edge]:
                del self.dbirths[key]
        elif mtype == MT.DBIRTH:
            self.dbirths[(edge, device)] = payload

        return {
            "type": str(mtype.value),
            "edge": edge,
            "device": device,
            "seq": raw.seq if raw.HasField("seq") else None,
            "timestamp": raw.timestamp if raw.HasField("timestamp") else None,
            "retain": bool(msg.retain),
            "metrics": [metric_json(m) for m in metrics],
        }

    # --- commands (main thread) ---

    def command(self, line):
        words = line.split()
        now = spb.get_current_timestamp()
        if words[0] == "rebirth" and len(words) == 2:
            mtype, edge, device = MT.NCMD, words[1], None
            metric = spb.Metric(timestamp=now, name="Node Control/Rebirth",
                                datatype=spb.DataType.BOOLEAN, value=True)
        elif words[0] == "ncmd" and len(words) >= 5:
            mtype, edge, device = MT.NCMD, words[1], None
            metric = make_metric(now, " ".join(words[2:-2]), words[-2], words[-1])
        elif words[0] == "dcmd" and len(words) >= 6:
            mtype, edge, device = MT.DCMD, words[1], words[2]
            metric = make_metric(now, " ".join(words[3:-2]), words[-2], words[-1])
        else:
            raise ValueError("usage: rebirth EDGE | ncmd EDGE NAME TYPE VALUE | "
                             "dcmd EDGE DEVICE NAME TYPE VALUE | quit")
        cls = spb.NCmd if mtype == MT.NCMD else spb.DCmd
        raw = cls(timestamp=now, metrics=(metric,)).encode(include_dtypes=True)
        topic = spb.Topic(group_id=self.group, message_type=mtype, edge_node_id=edge,
                          device_id=device)
        return self.client.publish(str(topic), raw, qos=0, retain=False)

    def run(self):
        self.client.connect_async(self.host, self.port, keepalive=10)
        self.client.loop_start()
        if not self.connected.wait(CONNECT_TIMEOUT_S):
            print(f"sparkplug_host: error: could not connect to the MQTT broker at "
                  f"{self.host}:{self.port} and subscribe within {CONNECT_TIMEOUT_S:g} s",
                  file=sys.stderr, flush=True)
            return 1
        for line in sys.stdin:
            line = line.strip()
            if not line:
                continue
            if line == "quit":
                break
            try:
                info = self.command(line)
            except Exception as exc:  # noqa: BLE001
                emit({"event": "bad-command", "line": line, "error": repr(exc)})
                continue
            try:
                info.wait_for_publish(timeout=5)
                if not info.is_published():
                    raise TimeoutError("not published within 5 s")
            except Exception as exc:  # noqa: BLE001
                emit({"event": "send-failed", "line": line, "error": repr(exc)})
                continue
            emit({"event": "sent", "line": line})
        self.client.disconnect()
        self.client.loop_stop()
        return 0


def make_metric(timestamp, name, type_name, text):
    if not name:
        raise ValueError("missing metric NAME")
    try:
        dtype = spb.DataType[type_name.upper()]
    except KeyError:
        raise ValueError(f"unknown Sparkplug DataType {type_name!r}") from None
    if dtype == spb.DataType.BOOLEAN:
        if text.lower() not in ("true", "false"):
            raise ValueError(f"BOOLEAN value must be true or false, not {text!r}")
        value = text.lower() == "true"
    elif dtype.name.startswith(("INT", "UINT")) and not dtype.name.endswith("_ARRAY"):
        value = int(text, 0)
    elif dtype in (spb.DataType.FLOAT, spb.DataType.DOUBLE):
        value = float(text)
    elif dtype in (spb.DataType.STRING, spb.DataType.TEXT, spb.DataType.UUID):
        value = text
    elif dtype == spb.DataType.BYTES:
        value = bytes.fromhex(text)
    elif dtype == spb.DataType.DATETIME:
        value = datetime.datetime.fromtimestamp(int(text, 0) / 1000, tz=datetime.timezone.utc)
    else:
        raise ValueError(f"DataType {dtype.name} is not supported in commands")
    metric = spb.Metric(timestamp=timestamp, name=name, datatype=dtype, value=value)
    metric.to_pb(include_dtype=True)  # range checks now, as a bad command
    return metric


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--group", required=True)
    args = ap.parse_args()
    return Host(args.host, args.port, args.group).run()


if __name__ == "__main__":
    sys.exit(main())
