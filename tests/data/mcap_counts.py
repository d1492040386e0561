"""An independent reader of a Ridgeline flight recording: the `mcap`
package from PyPI (not Ridgeline's code) reads the file and prints, as one
JSON object, each channel's topic, schema name, message encoding and
message count, and whether the file's summary (when it has one) agrees."""

import json
import sys

from mcap.reader import make_reader

with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    channels = {}
    for schema, channel, _message in reader.iter_messages():
        c = channels.setdefault(
            channel.topic,
            {
                "schema": schema.name if schema else "",
                "encoding": channel.message_encoding,
                "messages": 0,
            },
        )
        c["messages"] += 1
    summary = reader.get_summary()
    stats = summary.statistics if summary else None
    print(
        json.dumps(
            {
                "reader": "mcap " + __import__("mcap").__version__,
                "channels": channels,
                "summary_messages": stats.message_count if stats else None,
            }
        )
    )
