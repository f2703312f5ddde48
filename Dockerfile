# The btfscan image: the server, the workers and the command line (one image, the command picks the role).
# Stage 1 builds the dashboard with Node; stage 2 is Python with the built dashboard copied in.
FROM node:20-bookworm-slim AS dashboard
WORKDIR /front
COPY frontend/package.json frontend/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY frontend ./
RUN npm run build

FROM python:3.11-slim-bookworm
WORKDIR /app
ENV PYTHONUNBUFFERED=1 BTFSCAN_MIGRATIONS=/app/migrations BTFSCAN_STATIC=/app/frontend/dist
COPY requirements.lock pyproject.toml ./
RUN pip install --no-cache-dir --disable-pip-version-check -r requirements.lock
COPY backend backend
COPY migrations migrations
COPY --from=dashboard /front/dist frontend/dist
RUN pip install --no-cache-dir --disable-pip-version-check --no-deps --no-build-isolation -e .
EXPOSE 8000
CMD ["btfscan", "serve", "--host", "0.0.0.0", "--no-workers"]
