# sim-ctrl/rcll-sim: the simulation base pod: rcll-refbox (simulator + referee) and run-game.
#
# Built by scripts/build-images FROM sim-ctrl/deps (images/deps/Dockerfile: the
# dependencies' venv, built once), with sim_ctrl's wheel in the build context; tagged
# with a content hash of the sources and "latest"; buildable with
# `docker build --network none`.
ARG DEPS_IMAGE=sim-ctrl/deps:latest
FROM ${DEPS_IMAGE}
COPY sim_ctrl/ /wheels/sim_ctrl/
RUN python3 -m pip install --quiet --no-index --no-cache-dir --no-warn-script-location --no-deps \
      --disable-pip-version-check /wheels/sim_ctrl/*.whl \
 && rm -rf /wheels
LABEL org.opencontainers.image.title="sim-ctrl/rcll-sim" \
      org.opencontainers.image.description="sim_ctrl: the simulation base pod: rcll-refbox (simulator + referee) and run-game"
CMD ["rcll-refbox", "--help"]
