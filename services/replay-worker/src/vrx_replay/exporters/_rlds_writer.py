"""The RLDS writer process: TensorFlow and TFDS run in a child process of their own, never in the replay process.

Why a process: TensorFlow and Mesa's EGL/llvmpipe renderer cannot live in one process (both carry LLVM; importing
TensorFlow after a MuJoCo EGL context exists, or rendering after TensorFlow was imported, segfaults), and the
replay worker renders and exports in one process. The child is started with ``python -m`` (a fresh interpreter,
no renderer loaded), receives pickled requests on stdin and answers on a private copy of its stdout (its fd 1 is
pointed at stderr, so TensorFlow's own output cannot corrupt the replies). It also keeps TensorFlow's import time
(~10 s) and memory out of the worker until an RLDS export is asked for.

Requests: ("open", data_dir, spec, first_example) -> None; ("add", example, split) -> None; ("close",) -> None.
Replies: ("ok", value) or ("error", message).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from typing import IO, Any

from vrx_replay.exporters.base import DatasetSpec, ExportError

EPISODES_PER_SHARD = 16  # ~300-frame 256x256 RGB-D episodes: shards of a few hundred MB at most
VERSION = "1.0.0"


def tfds_features(spec: DatasetSpec, name_docs: dict[str, str], example: dict[str, Any]) -> Any:
    """The TFDS FeaturesDict of the OXE layout, with shapes taken from the first episode's example."""
    import tensorflow as tf
    import tensorflow_datasets as tfds

    steps = example["steps"]
    observation: dict[str, Any] = {}
    for key, array in steps["observation"].items():
        if key == "state":
            observation[key] = tfds.features.Tensor(shape=array.shape[1:], dtype=tf.float32, doc=name_docs[key])
        else:
            dtype = tf.uint8 if array.dtype.name == "uint8" else tf.uint16
            observation[key] = tfds.features.Image(
                shape=array.shape[1:], dtype=dtype, encoding_format="png", doc=name_docs[key]
            )
    step_features = {
        "observation": tfds.features.FeaturesDict(observation),
        "action": tfds.features.Tensor(shape=steps["action"].shape[1:], dtype=tf.float32, doc=name_docs["action"]),
        "language_instruction": tfds.features.Text(),
        "reward": tfds.features.Scalar(dtype=tf.float32),
        "discount": tfds.features.Scalar(dtype=tf.float32),
        "is_first": tfds.features.Scalar(dtype=tf.bool),
        "is_last": tfds.features.Scalar(dtype=tf.bool),
        "is_terminal": tfds.features.Scalar(dtype=tf.bool),
    }
    metadata = {
        key: tfds.features.Scalar(dtype=tf.bool if isinstance(value, bool) else tf.int64)
        if isinstance(value, bool | int)
        else tfds.features.Text()
        for key, value in example["episode_metadata"].items()
    }
    return tfds.features.FeaturesDict(
        {"steps": tfds.features.Dataset(step_features), "episode_metadata": tfds.features.FeaturesDict(metadata)}
    )


class _Writer:
    """TFDS's SequentialWriter over one dataset folder (in the child process)."""

    def __init__(self, data_dir: str, spec: DatasetSpec, name: str, docs: dict[str, str], example: Any) -> None:
        import tensorflow_datasets as tfds
        from tensorflow_datasets.core import dataset_info, sequential_writer

        info = dataset_info.DatasetInfo(
            builder=dataset_info.DatasetIdentity(name=name, data_dir=data_dir, module_name="", version=VERSION),
            description=spec.description or f"{spec.name}: {spec.robot} demonstrations (VRobotix)",
            features=tfds_features(spec, docs, example),
            metadata=tfds.core.MetadataDict(
                robot=spec.robot,
                fps=spec.fps,
                cameras=list(spec.cameras),
                depth_unit="mm",
                **{f"extra_{k}": v for k, v in sorted(spec.extra.items())},
            ),
        )
        self.writer = sequential_writer.SequentialWriter(info, max_examples_per_shard=EPISODES_PER_SHARD)
        # a tf.train.Example's features are a protobuf map, which protobuf serializes in an order that differs
        # between processes unless asked for its deterministic (sorted) form
        self.writer._serializer = _deterministic_serializer(info.features.get_serialized_info())

    def add(self, example: Any, split: str) -> None:
        # a split exists once it has an episode (an empty split would be a split with no shards to read)
        self.writer.initialize_splits([split], fail_if_exists=False)
        self.writer.add_examples({split: [example]})

    def close(self) -> None:
        self.writer.close_all()


def _deterministic_serializer(specs: Any) -> Any:
    from tensorflow_datasets.core import example_serializer

    class DeterministicSerializer(example_serializer.ExampleSerializer):  # type: ignore[misc]
        def serialize_example(self, example: Any) -> Any:
            return self.get_tf_example(example).SerializeToString(deterministic=True)

    return DeterministicSerializer(specs)


def serve(requests: IO[bytes], replies: IO[bytes]) -> None:
    """The child's loop: one reply per request, until "close" or the end of the input."""
    writer: _Writer | None = None
    while True:
        try:
            request = pickle.load(requests)
        except EOFError:
            return
        try:
            if request[0] == "open":
                writer = _Writer(*request[1:])
            elif request[0] == "add" and writer is not None:
                writer.add(*request[1:])
            elif request[0] == "close" and writer is not None:
                writer.close()
            else:
                raise ValueError(f"unexpected request {request[0]!r}")
            reply: tuple[str, Any] = ("ok", None)
        except Exception as exc:  # sent back whole: the parent raises it as an ExportError
            reply = ("error", f"{type(exc).__name__}: {exc}")
        pickle.dump(reply, replies, protocol=pickle.HIGHEST_PROTOCOL)
        replies.flush()
        if request[0] == "close":
            return


class WriterProcess:
    """The parent's handle on the writer process."""

    def __init__(self) -> None:
        env = {
            **os.environ,
            "TF_CPP_MIN_LOG_LEVEL": os.environ.get("TF_CPP_MIN_LOG_LEVEL", "2"),
        }
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "vrx_replay.exporters._rlds_writer"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
        )

    def call(self, *request: Any) -> Any:
        proc = self._proc
        assert proc.stdin is not None and proc.stdout is not None
        try:
            pickle.dump(request, proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.flush()
            status, value = pickle.load(proc.stdout)
        except (EOFError, BrokenPipeError, OSError):
            code = proc.wait()
            raise ExportError(
                f"the RLDS writer process exited with code {code} during {request[0]!r}; its error is in the"
                " worker's stderr"
            ) from None
        if status != "ok":
            raise ExportError(f"the RLDS writer failed during {request[0]!r}: {value}")
        return value

    def close(self) -> None:
        if self._proc.stdin is not None and not self._proc.stdin.closed:
            self._proc.stdin.close()
        self._proc.wait()


def main() -> None:
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything else written to stdout (TensorFlow's C++ side included) goes to stderr
    sys.stdout = sys.stderr
    serve(sys.stdin.buffer, replies)


if __name__ == "__main__":
    main()
