# The documentation site: `make docs` generates docs/reference/ (tools/docs_reference.py, from the
# code; git-ignored) and builds this into out/site/ with --strict, so a broken link, a missing
# anchor or a page left out of the nav fails the build.
site_name: pinnbot
site_description: Physics-informed neural inverse kinematics in a closed robot loop over Eclipse Zenoh
docs_dir: docs
site_dir: out/site
# Pages as files (getting-started.html), so that out/site/ also reads from the file system.
use_directory_urls: false

theme:
  name: material
  # No Google Fonts: the site loads nothing from outside when viewed (system fonts instead).
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

# Not material's `offline` plugin: it adds a script from a CDN (the iframe-worker shim).
plugins:
  - search

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true

validation:
  omitted_files: warn
  not_found: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - How it fits together: architecture.md
  - The RPA pipeline: rpa-keywords.md
  - The HTTP gateway: gateway.md
  - Configuration: configuration.md
  - Reference (generated):
      - Every setting: reference/configuration.md
      - HTTP API: reference/http-api.md
      - Zenoh keys: reference/zenoh-keys.md
      - Access rules: reference/access.md
  - Capabilities:
      - Spatial arms: capabilities/spatial-arms.md
      - Your own robot (URDF): capabilities/urdf.md
      - Fleets: capabilities/fleets.md
      - Pinn replicas: capabilities/pinn-replicas.md
      - Two hosts: capabilities/two-hosts.md
      - Containers: capabilities/containers.md
      - ROS 2 bridge: capabilities/ros2-bridge.md
      - CNN locator: capabilities/cnn-locator.md
      - Reliability: capabilities/reliability.md
      - Secure bus: capabilities/secure-bus.md
      - Python client: capabilities/python-client.md
      - Collision-free IK: capabilities/collision-free-ik.md
  - Results: results.md
  - How far this design goes: design-limits.md
