# Until the lab server exists (issue 4: PostgreSQL, the API server and one worker per rig), compose runs
# the sampling core's reproduction of the paper in a container: `docker compose up` == `make run`.
services:
  experiment:
    image: python:3.11-bookworm
    working_dir: /src
    command: ["make", "run"]
    volumes:
      - .:/src
      - venv:/src/.venv
      - results:/src/out
volumes:
  venv:
  results:
