"""Decodes every channel of a CAADRL run log with the PyPI packages `mcap` and
`mcap-protobuf-support` alone (no project code): the schema comes from the
file. Usage: python mcap_interop.py RUN.mcap. Exits non-zero if a channel is
missing or a message does not decode."""

import sys
from collections import Counter

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

EXPECTED = {"/train/metrics", "/train/episodes", "/eval/results", "/weights", "/events", "/eval/route"}


def main(path: str) -> int:
    counts: Counter = Counter()
    steps = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            if channel.topic == "/train/metrics":
                steps.append(decoded.step)
            if channel.topic == "/train/episodes":
                assert decoded.batch.rollouts, "an episode batch without rollouts"
            if channel.topic == "/eval/route":
                # Foxglove's 3D panel finds scenes by this schema name.
                assert _schema.name == "foxglove.SceneUpdate", _schema.name
                entity = decoded.entities[0]
                nodes = len(entity.spheres) + len(entity.cubes)
                assert len(entity.lines[1].points) == nodes, "the tour does not visit every node once"
    missing = EXPECTED - set(counts)
    print(f"{path}: {dict(counts)}")
    if missing:
        print(f"missing channels: {sorted(missing)}", file=sys.stderr)
        return 1
    if steps != list(range(1, len(steps) + 1)):
        print(f"metrics steps are not 1..n: {steps}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
