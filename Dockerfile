# embody: the console and service, CPU build of PyTorch. Build: docker build -t embody .
# Run: docker run -p 8000:8000 -e EMBODY_API_TOKEN=change-me --cap-add SYS_NICE embody
#   The scene is at /scene/ on the same port. SYS_NICE lets the servo loop's process take SCHED_FIFO (a host
#   with real-time group scheduling may also want --cpu-rt-runtime); refused, it says so once and runs at
#   ordinary priority. The image serves the real service: nothing drives the arm until an operator connects.
#   The synthetic demo operator only when asked for: -e EMBODY_DEMO=true.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/embody
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch==2.13.0"
COPY pyproject.toml README.md ./
COPY app ./app
COPY static ./static
COPY models ./models
RUN pip install -e . && mkdir -p recordings data
# Compile the hot path's numba kernels into their on-disk cache now, so the container starts without it.
RUN python -c "import app.servo.process, app.robots.sim"
EXPOSE 8000
# Bound to 0.0.0.0 the service refuses to start without EMBODY_API_TOKEN.
CMD ["embody", "serve", "--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080"]
