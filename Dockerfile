# Repositioning Studio on Debian with Python 3.11, CPU only.
#   docker build -t repositioning-studio .
#   docker run --rm -p 8000:8000 -p 8080:8080 -v studio-data:/data repositioning-studio
# The container serves beyond loopback, so every request needs the access token: it is generated
# at start and printed ("studio: access token ..."), unless you pass your own of at least 16
# characters with -e STUDIO_TOKEN=... . The episode library lives in the /data volume.
FROM python:3.11-slim-bookworm
RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /studio
COPY pyproject.toml README.md ./
COPY studio ./studio
COPY policy ./policy
COPY studio_web ./studio_web
RUN pip install --no-cache-dir torch==2.13.0 \
    && pip install --no-cache-dir -e .
ENV MUJOCO_GL=egl
VOLUME /data
EXPOSE 8000 8080
CMD ["studio", "serve", "--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080", "--data", "/data"]
