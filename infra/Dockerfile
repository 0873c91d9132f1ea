# One image for every VRobotix service: the locked environment of the workspace, headless Mesa for rendering.
FROM python:3.11-slim-bookworm
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends ffmpeg libegl1 libgl1-mesa-dri libosmesa6 \
 && rm -rf /var/lib/apt/lists/*
RUN pip install --no-cache-dir uv
WORKDIR /app
COPY . /app
RUN uv sync --frozen --no-dev --compile-bytecode && .venv/bin/python -m compileall -q schemas/src services/*/src src
ENV PATH=/app/.venv/bin:$PATH MUJOCO_GL=egl PYTHONUNBUFFERED=1
# The sim-worker's compiled IK kernels (numba) are compiled here, into the image's cache, not by every container.
RUN python -c "from vrx_sim.control.ik import compile_kernels; compile_kernels()"
