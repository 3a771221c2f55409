# One image for every role (Ray head, Ray worker, coordinator): the same Ray, torch and project
# everywhere, as Ray requires. CPU torch only.
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 \
    RAY_USAGE_STATS_ENABLED=0

RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential swig \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/minsub-orch
COPY pyproject.toml README.md constraints.txt ./
COPY minsub_core ./minsub_core
COPY workers ./workers
COPY db ./db
COPY orchestrator ./orchestrator
COPY cli ./cli
# The CPU wheel index keeps pip from resolving torch to a multi-GB CUDA build; the rest at the
# lock's versions (constraints.txt), as the README installs them, so that every image of a
# cluster has the Ray, SB3 and gymnasium the tests passed with.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
 && pip install -c constraints.txt .

COPY docker/entrypoint.sh /usr/local/bin/minsub-entrypoint
RUN chmod +x /usr/local/bin/minsub-entrypoint
WORKDIR /data
ENTRYPOINT ["minsub-entrypoint"]
CMD ["coordinator"]
