#!/usr/bin/env python3
"""Checks `linegate regmap --format codesys` against `--format csv`, with the standard library's
XML parser (not linegate's code): plcopen_check.py MAP.xml MAP.csv

- the file is PLCopen XML (namespace tc6_0200) with one constant global variable list
  LINEGATE_MAP in CODESYS's globalvars extension;
- every variable name is an IEC 61131-3 identifier, unique without regard to case;
- every register of the CSV has its address as a UINT constant, every named bit its mask as a
  WORD constant (16#xxxx), under the map's name; and under the unit's own name where the CSV
  gives an alias that makes a distinct identifier.
Prints a summary line; exits 1 with the first mismatches otherwise.
"""
import csv
import re
import sys
import xml.etree.ElementTree as ET

NS = {"p": "http://www.plcopen.org/xml/tc6_0200"}
IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def identifier(name):
    out = ""
    for c in name:
        c = c if (c.isascii() and c.isalnum()) else "_"
        if c == "_" and (not out or out.endswith("_")):
            continue
        out += c
    out = out.rstrip("_")
    if not out:
        return None
    if out[0].isdigit():
        out = "n_" + out
    return out


def main(xml_path, csv_path):
    errors = []
    root = ET.parse(xml_path).getroot()
    if root.tag != "{%s}project" % NS["p"]:
        errors.append(f"root element is {root.tag}, not a PLCopen tc6_0200 project")
    for required in ("p:fileHeader", "p:contentHeader", "p:types", "p:instances"):
        if root.find(required, NS) is None:
            errors.append(f"no {required}")
    gvls = root.findall("p:addData/p:data/p:globalVars", NS)
    if len(gvls) != 1 or gvls[0].get("name") != "LINEGATE_MAP" or gvls[0].get("constant") != "true":
        errors.append(f"expected one constant globalVars LINEGATE_MAP, found {[(g.get('name'), g.get('constant')) for g in gvls]}")
        print("\n".join(errors))
        return 1
    values = {}
    seen = set()
    for v in gvls[0].findall("p:variable", NS):
        name = v.get("name")
        if not IDENT.match(name) or "__" in name or name.endswith("_"):
            errors.append(f"{name!r} is not an IEC identifier")
        if name.lower() in seen:
            errors.append(f"{name!r} twice (IEC identifiers ignore case)")
        seen.add(name.lower())
        ty = [t.tag.split("}")[1] for t in v.find("p:type", NS)]
        value = v.find("p:initialValue/p:simpleValue", NS).get("value")
        values[name] = (ty[0] if ty else None, value)
    rows = list(csv.DictReader(open(csv_path, newline="")))
    expected = {}
    aliases = {}
    for r in rows:
        if r["bit"] == "":
            want = ("UINT", r["address"])
        else:
            want = ("WORD", "16#%04X" % (1 << int(r["bit"])))
        expected[identifier(r["name"])] = want
        if r["alias"]:
            # Grouped regardless of case, as IEC identifiers compare.
            aliases.setdefault(identifier(r["alias"]).lower(), []).append((identifier(r["alias"]), want))
    for name, want in expected.items():
        got = values.get(name)
        if got != want:
            errors.append(f"{name}: {got} in the XML, {want} from the CSV")
    generic = {n.lower() for n in expected}
    alias_count = 0
    alias_names = set()
    for key, wants in aliases.items():
        names = {n for n, _ in wants}
        alias_names |= names
        if len(wants) == 1 and key not in generic:
            name, want = wants[0]
            alias_count += 1
            if values.get(name) != want:
                errors.append(f"alias {name}: {values.get(name)} in the XML, {want} from the CSV")
        else:
            for name in names:
                if name in values and name not in expected:
                    errors.append(f"alias {name} collides but is in the XML")
    extra = set(values) - set(expected) - alias_names
    if extra:
        errors.append(f"constants the CSV does not have: {sorted(extra)[:5]}")
    if errors:
        print("\n".join(errors[:20]))
        return 1
    print(f"plcopen: {len(values)} constants, {len(expected)} from the map's names, {alias_count} under the units' own names")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
