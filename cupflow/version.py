"""cupflow's version, and the version of its model."""

__version__ = "0.2.0"

#: Bumped whenever a change alters computed numbers: part of every case id, so
#: results of an older model are never reused.
MODEL_VERSION = "2"
