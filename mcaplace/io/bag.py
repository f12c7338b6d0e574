"""A ROS 2 bag folder (`ros2 bag record -s mcap`: metadata.yaml and .mcap splits) as the records of one
recording (`BagFolder`, what a Recording holds): its splits in order, each an McapFile, merged."""

from __future__ import annotations

import heapq
from pathlib import Path

from mcap.records import Attachment, Channel, Schema

from mcaplace.errors import McaplaceError, one_line
from mcaplace.io.mcapfile import ChannelInfo, McapFile
from mcaplace.io.names import natural_key

MAX_BAG_METADATA = 16 << 20  # bytes of a bag's metadata.yaml: rosbag2 writes kilobytes


def _listed_splits(listed: Path) -> list[str]:
    """The split files a bag's metadata.yaml lists (`rosbag2_bagfile_information.relative_file_paths`),
    read with a YAML parser (safe: plain values only); [] where it lists none."""
    import yaml

    if listed.stat().st_size > MAX_BAG_METADATA:
        raise McaplaceError(listed, f"is larger than a bag's metadata ({MAX_BAG_METADATA >> 20} MiB)")
    try:
        info = yaml.safe_load(listed.read_text(encoding="utf-8", errors="replace"))
    except (yaml.YAMLError, RecursionError) as exc:
        raise McaplaceError(listed, f"is not YAML ({one_line(str(exc))[:160]})") from None
    info = info.get("rosbag2_bagfile_information", info) if isinstance(info, dict) else None
    names = info.get("relative_file_paths") if isinstance(info, dict) else None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        return []
    return names


def bag_splits(folder: Path) -> list[Path] | None:
    """The split files of a ROS 2 bag folder (`ros2 bag record -s mcap`: metadata.yaml and .mcap splits),
    in order: as metadata.yaml lists them, else in natural name order; None if the folder is not a bag."""
    listed = folder / "metadata.yaml"
    files = sorted(p for p in folder.glob("*.mcap") if p.is_file())
    if listed.is_file():
        names = _listed_splits(listed)
        if names:
            missing = [n for n in names if not (folder / n).is_file()]
            if missing:
                raise McaplaceError(folder, f"split {missing[0]} listed in metadata.yaml is missing "
                                            f"({len(missing)} of {len(names)} splits missing)")
            return [folder / n for n in names]
    if not files:
        return None
    return sorted(files, key=lambda p: natural_key(p.name))


class BagFolder:
    """A ROS 2 bag folder's records (what a Recording holds): its splits in order, each an McapFile,
    channels merged by topic, messages in log-time order across splits (a damaged split is read up to its
    damage, with a warning that names it)."""

    def __init__(self, path: Path, splits: list[Path]):
        self.path, self.splits = path, splits
        self.parts: list[McapFile] = []
        try:
            for split in splits:
                self.parts.append(McapFile(split))
        except BaseException:
            self.close()
            raise
        self.size = sum(p.size for p in self.parts)
        damaged = [f"{p.path.name}: {p.truncated}" for p in self.parts if p.truncated]
        self.truncated = "; ".join(damaged) or None
        self.indexed = all(p.indexed for p in self.parts)

    def close(self) -> None:
        for p in self.parts:
            p.close()

    def channels(self) -> list[ChannelInfo]:
        merged: dict[str, ChannelInfo] = {}
        for part in self.parts:
            for c in part.channels():
                if c.topic in merged:
                    known = merged[c.topic]
                    if known.message_count is not None and c.message_count is not None:
                        known.message_count += c.message_count
                else:
                    merged[c.topic] = ChannelInfo(len(merged) + 1, c.topic, c.schema_name, c.schema_encoding,
                                                  c.message_encoding, c.message_count, c.metadata)
        return list(merged.values())

    def channel_records(self) -> list[tuple[Schema | None, Channel]]:
        """Each topic's channel record (its first split's) and schema."""
        first: dict[str, tuple[Schema | None, Channel]] = {}
        for part in self.parts:
            for schema, channel in part.channel_records():
                first.setdefault(channel.topic, (schema, channel))
        return list(first.values())

    def iter_messages(self, topics: list[str] | None = None):
        streams = [p.iter_messages(topics) for p in self.parts]
        # Splits follow each other in time; merged by log time, so that an overlap keeps the order too.
        yield from heapq.merge(*streams, key=lambda item: item[2].log_time)

    def metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        for p in self.parts:
            out.update(p.metadata())
        return out

    def attachments(self) -> list[Attachment]:
        return [a for p in self.parts for a in p.attachments()]

    def header(self) -> tuple[str, str]:
        return self.parts[0].header()

    def time_range(self) -> tuple[int, int] | None:
        spans = [s for s in (p.time_range() for p in self.parts) if s]
        return (min(s[0] for s in spans), max(s[1] for s in spans)) if spans else None
