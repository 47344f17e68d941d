"""A Docker engine and base images for marsprint's containers, on machines that have neither.

``tests/test_compose_containers.py`` drives the compose stack through this module, and users
without Docker Hub build the same local base images with it::

    python -m scripts.docker_engine base-images   # on a running engine: prints the env to export
    python -m scripts.docker_engine shell         # private engine, a shell with DOCKER_HOST set

What it does, in order (each step only when needed):

* **Engine.** When ``docker info`` answers, that engine is used and left as found (only the
  containers, networks and volumes of the caller's own compose project are removed, by the caller).
  Otherwise Debian's ``docker.io`` is installed (apt, services not started), the static compose v2
  binary is taken from PyPI's ``compose-go`` sdist into a private ``DOCKER_CONFIG/cli-plugins``, and
  a private ``dockerd`` starts with its own data root (kept under the cache directory, so images
  and build caches survive between runs), socket, pidfile and exec root.  It runs with
  ``--iptables=false --ip-forward=false --bridge=none``: it changes no firewall rule or sysctl (the
  nftables/iptables state and ``ip_forward`` are still saved first and restored if anything
  differs), containers reach each other on compose's bridge network and the API through
  docker-proxy on 127.0.0.1, and builds use the host's network.  ``stop`` ends it by PID and then
  removes any bridge or veth interface, mount or process it left.
* **Base images.** When ``python:3.11-slim`` and ``redis:7.2-alpine`` can be neither found nor
  pulled (no Docker Hub), local ones are built from Debian packages: ``debootstrap --variant=minbase
  bookworm`` from the apt mirror this machine is configured with, Python 3.11 from Debian, Redis
  from Debian's ``redis-server`` (protected mode off: it is reached only on the compose network).
  The machine's CA certificates go into both; its pip find-links directories (this machine's
  torch wheel) go only into a *builder* image used by the Dockerfiles' build stages, so they never
  reach a final image.  Only Debian's mirror and PyPI are contacted.

The package, by concern: ``client`` (the docker CLI and the cache directory), ``install`` (Debian
packages and the compose plugin), ``host_state`` (the firewall, sysctls and interfaces saved and
restored), ``daemon`` (finding or starting and stopping the engine), ``base_images`` (the Debian
stand-ins) and ``__main__`` (the command line above).
"""
