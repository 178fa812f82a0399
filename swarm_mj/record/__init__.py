"""Episodes to MCAP: record (``EpisodeWriter``), read back (``read_recording``), re-simulate
exactly and render (``replay``). Files open in Foxglove as a 3D scene and convert to Rerun
(Foxglove's own schemas in protobuf, from the Foxglove SDK).

Imports only what the writer needs; rendering and verification load on demand.
"""

from swarm_mj.record.reader import Recording, RecordingError, read_recording
from swarm_mj.record.writer import (
    EpisodeWriter,
    McapEpisodeSink,
    random_policy,
    record_episodes,
)

__all__ = [
    "EpisodeWriter",
    "McapEpisodeSink",
    "Recording",
    "RecordingError",
    "random_policy",
    "read_recording",
    "record_episodes",
]
