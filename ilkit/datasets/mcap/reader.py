"""Read the mapped topics of one MCAP file into time-sorted streams of extracted values."""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ilkit.datasets.mcap.config import FeatureMap, ImportConfig, McapInputError
from ilkit.datasets.mcap.extractors import EXTRACTORS, ExtractError, FieldExtractor, normalize_type, stamp_ns


@dataclass
class Stream:
    """One feature's messages: stamps (ns, sorted, unique) and extracted values."""

    stamps: np.ndarray
    values: list[Any]


@dataclass
class ReadCounts:
    messages: int = 0
    stamp_fallbacks: dict[str, int] = field(default_factory=dict)  # header stamp absent -> log time
    reordered: dict[str, int] = field(default_factory=dict)  # messages whose stamp went backwards
    duplicates: dict[str, int] = field(default_factory=dict)  # repeated stamps dropped (first kept)


class _JsonDecoderFactory:
    """Decodes `json` message encoding (Foxglove's JSON schemas) with the standard library."""

    def decoder_for(self, message_encoding: str, schema: Any) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


def decoder_factories() -> list[Any]:
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

    return [Ros2DecoderFactory(), ProtobufDecoderFactory(), _JsonDecoderFactory()]


def make_extractor(f: FeatureMap) -> Callable[[Any], Any]:
    if f.extractor is not None:
        return EXTRACTORS[f.extractor][0](f.options)
    return FieldExtractor(f.fields)


def _check_type(path: Path, f: FeatureMap, schema_name: str) -> None:
    got = normalize_type(schema_name)
    if f.type is not None and normalize_type(f.type) != got:
        raise McapInputError(f"{path}: topic {f.topic}: message type is {schema_name!r}, config expects {f.type!r}")
    if f.extractor is not None and f.type is None and got not in EXTRACTORS[f.extractor][1]:
        raise McapInputError(f"{path}: topic {f.topic}: extractor {f.extractor!r} reads "
                             f"{', '.join(EXTRACTORS[f.extractor][1])}, the topic has {schema_name!r}")


def _decoder(path: Path, topic: str, schema: Any, encoding: str, factories: list[Any]) -> Callable[[bytes], Any]:
    name = schema.name if schema is not None else "(none)"
    for factory in factories:
        try:
            dec = factory.decoder_for(encoding, schema)
        except Exception as e:  # a schema the decoder library cannot parse
            raise McapInputError(f"{path}: topic {topic}: cannot parse schema {name!r}: {e}") from e
        if dec is not None:
            return dec
    enc = schema.encoding if schema is not None else "-"
    raise McapInputError(f"{path}: topic {topic}: unknown schema {name!r} (schema encoding {enc!r}, "
                         f"message encoding {encoding!r}); supported: ROS 2 msg (cdr), protobuf, JSON")


def read_file(path: Path, cfg: ImportConfig) -> tuple[dict[str, Stream], np.ndarray, ReadCounts]:
    """Streams per feature key, the split-marker stamps (ns) and counts. Raises McapInputError on bad input."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    by_topic: dict[str, list[FeatureMap]] = {}
    for f in cfg.features:
        by_topic.setdefault(f.topic, []).append(f)
    extract = {f.key: make_extractor(f) for f in cfg.features}
    raw: dict[str, list[tuple[int, int, Any]]] = {f.key: [] for f in cfg.features}  # (stamp, order, value)
    markers: list[int] = []
    counts = ReadCounts()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    factories = decoder_factories()
    topic = None
    try:
        stream = open(path, "rb")
    except OSError as e:
        raise McapInputError(f"{path}: cannot open: {e.strerror or e}") from e
    with stream:
        try:
            reader = make_reader(stream)
            try:
                reader.get_summary()
            except (McapError, struct.error, EOFError, ValueError, OSError) as e:
                raise McapInputError(f"{path}: truncated or corrupt MCAP file: no valid header and footer "
                                     f"({type(e).__name__}); was the recording cut off?") from e
            for schema, channel, message in reader.iter_messages(topics=cfg.topics, log_time_order=False):
                topic = channel.topic
                counts.messages += 1
                if topic == cfg.split_topic:
                    markers.append(message.log_time)
                    if topic not in by_topic:
                        continue
                dec = decoders.get(channel.id)
                if dec is None:
                    for f in by_topic[topic]:
                        _check_type(path, f, schema.name if schema is not None else "")
                    dec = decoders[channel.id] = _decoder(path, topic, schema, channel.message_encoding, factories)
                try:
                    msg = dec(message.data)
                except Exception as e:  # a payload that does not match its schema
                    raise McapInputError(f"{path}: topic {topic}: cannot decode message {counts.messages} "
                                         f"({type(e).__name__}: {e})") from e
                for f in by_topic[topic]:
                    t = message.log_time
                    if (f.stamp or cfg.stamp) == "header":
                        header = stamp_ns(msg)
                        if header is None:
                            counts.stamp_fallbacks[f.key] = counts.stamp_fallbacks.get(f.key, 0) + 1
                        else:
                            t = header
                    try:
                        value = extract[f.key](msg)
                    except ExtractError as e:
                        raise McapInputError(f"{path}: topic {topic}: {e}") from e
                    except (TypeError, ValueError, AttributeError) as e:  # e.g. a JSON null where a number goes
                        raise McapInputError(f"{path}: topic {topic}: feature {f.key!r}: bad message "
                                             f"({type(e).__name__}: {e})") from e
                    raw[f.key].append((t, len(raw[f.key]), value))
        except McapInputError:
            raise
        except (McapError, struct.error, EOFError, ValueError, OSError, KeyError) as e:
            where = f" (after topic {topic}, message {counts.messages})" if topic else ""
            raise McapInputError(f"{path}: truncated or corrupt MCAP file{where}: "
                                 f"{type(e).__name__}: {e or 'unexpected end of data'}") from e
    if counts.messages == 0:
        raise McapInputError(f"{path}: empty log: no messages on the mapped topics ({', '.join(cfg.topics)})")
    streams = {}
    for f in cfg.features:
        items = raw[f.key]
        if not items:
            if f.required:
                raise McapInputError(f"{path}: topic {f.topic} (feature {f.key!r}) is absent or has no messages")
            continue
        stamps = np.array([t for t, _, _ in items], dtype=np.int64)
        back = int(np.sum(np.diff(stamps) < 0))
        if back:
            if cfg.out_of_order == "error":
                raise McapInputError(f"{path}: topic {f.topic}: {back} out-of-order timestamps "
                                     "(set time.out_of_order: sort to reorder them)")
            counts.reordered[f.key] = back
        order = np.argsort(stamps, kind="stable")
        stamps = stamps[order]
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        if not keep.all():
            counts.duplicates[f.key] = int((~keep).sum())
        streams[f.key] = Stream(stamps[keep], [items[i][2] for i in order[keep]])
    return streams, np.array(sorted(markers), dtype=np.int64), counts
