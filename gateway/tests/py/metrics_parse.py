"""Parses a Prometheus text exposition (stdin) with prometheus_client's parser (a third-party
reading of linegate's /metrics) and prints it as JSON: one object per family, with its type,
help and samples ([name, labels, value]). Infinities and NaN are written as strings."""
import json
import math
import sys

from prometheus_client.parser import text_string_to_metric_families


def number(v):
    return v if math.isfinite(v) else str(v)


families = []
for f in text_string_to_metric_families(sys.stdin.read()):
    families.append(
        {
            "name": f.name,
            "type": f.type,
            "help": f.documentation,
            "samples": [[s.name, s.labels, number(s.value)] for s in f.samples],
        }
    )
json.dump(families, sys.stdout)
