# The btfscan image: the server, the workers and the command line (one image, the command picks the role).
FROM python:3.11-slim-bookworm
WORKDIR /app
ENV PYTHONUNBUFFERED=1 BTFSCAN_MIGRATIONS=/app/migrations
COPY requirements.lock pyproject.toml ./
RUN pip install --no-cache-dir --disable-pip-version-check -r requirements.lock
COPY backend backend
COPY migrations migrations
COPY frontend frontend
RUN pip install --no-cache-dir --disable-pip-version-check --no-deps --no-build-isolation -e .
EXPOSE 8000
CMD ["btfscan", "serve", "--host", "0.0.0.0", "--no-workers"]
