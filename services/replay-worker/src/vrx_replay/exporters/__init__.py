"""Dataset exporters, one module per format (lerobot, rlds, hdf5, rosbag), behind ``base.Exporter``."""

from vrx_replay.exporters.base import DatasetSpec, Exporter, ExportError, exporter_formats, make_exporter

__all__ = ["DatasetSpec", "ExportError", "Exporter", "exporter_formats", "make_exporter"]
