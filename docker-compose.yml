# LFG-Nav services. Profiles:
#   sim    - everything on one machine with the simulated robot (router, sim, perception, mapping, planner)
#   robot  - the robot: router (TLS link for the laptop, ACL), zenoh-bridge-ros2dds and the ROS 2 bridge
#            (services/ros2) for the robot's own drivers, perception, mapping, planner; each service logs in as
#            its own Zenoh user (deploy/README.md: make the secrets first; docs/robot.md)
#   laptop - the laptop: its own router linked to the robot's, and the LLM service
# The LLM service also runs in the sim profile. LFG_LLM_BACKEND=openai with LFG_LLM_BASE_URL,
# LFG_LLM_MODEL and LFG_LLM_API_KEY (from your shell or an .env file, never committed) uses a remote model.
x-service: &service
  build: { context: ., dockerfile: deploy/Dockerfile }
  image: lfg-nav:latest
  restart: unless-stopped
  environment: &env
    LFG_ROBOT_ID: ${LFG_ROBOT_ID:-r1}
    LFG_ROUTER: tcp/router:7447
    LFG_HTTP_HOST: 0.0.0.0
    LFG_LOG_LEVEL: ${LFG_LOG_LEVEL:-INFO}

services:
  router:
    image: eclipse/zenoh:1.10.2
    profiles: ["sim"]
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes: ["./deploy/router-local.json5:/etc/zenoh/router.json5:ro"]
    ports: ["7447:7447"]

  router-robot:
    image: eclipse/zenoh:1.10.2
    profiles: ["robot"]
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes: ["./deploy/router-robot.json5:/etc/zenoh/router.json5:ro"]
    secrets:
      - { source: zenoh-users, target: zenoh-users.txt }
      - { source: ca, target: ca.pem }
      - { source: robot-key, target: robot-key.pem }
      - { source: robot-cert, target: robot-cert.pem }
    # 7447 on the robot's loopback only: for zenoh-bridge-ros2dds, which runs on the host's network
    ports: ["127.0.0.1:7447:7447", "7448:7448"]
    networks: { default: { aliases: ["router"] } }

  router-laptop:
    image: eclipse/zenoh:1.10.2
    profiles: ["laptop"]
    # the laptop's password for the robot's router comes from the environment (an .env file, never committed;
    # deploy/make-secrets.sh writes one); without it the robot's router refuses the link
    command: ["-c", "/etc/zenoh/router.json5",
              "--cfg", "transport/auth/usrpwd:{user: \"laptop\", password: \"${LFG_ZENOH_LAPTOP_PASSWORD:-}\"}"]
    volumes: ["./deploy/router-laptop.json5:/etc/zenoh/router.json5:ro"]
    secrets:
      - { source: ca, target: ca.pem }
      - { source: laptop-key, target: laptop-key.pem }
      - { source: laptop-cert, target: laptop-cert.pem }
    networks: { default: { aliases: ["router"] } }

  sim: &sim
    <<: *service
    profiles: ["sim"]
    command: ["python", "-m", "services.sim"]
    environment: &sim-env
      <<: *env
      LFG_SIM_HTTP_PORT: "8101"
      LFG_SIM_MODE: ${LFG_SIM_MODE:-lockstep}
      LFG_SIM_GIBSON_DIR: /data/gibson-semmap
      # a sim that restarts goes on with its episode
      LFG_SIM_STATE_PATH: /state/sim-episode.json
    volumes: ["${LFG_GIBSON_DIR:-./data/gibson-semmap}:/data/gibson-semmap:ro", "sim-state:/state"]
    ports: ["8101:8101"]

  perception: &perception
    <<: *service
    profiles: ["sim"]
    command: ["python", "-m", "services.perception"]
    environment: &perception-env
      <<: *env
      LFG_PERCEPTION_HTTP_PORT: "8102"
    ports: ["8102:8102"]

  mapping: &mapping
    <<: *service
    profiles: ["sim"]
    command: ["python", "-m", "services.mapping"]
    environment: &mapping-env
      <<: *env
      LFG_MAPPING_HTTP_PORT: "8103"
      # a mapping that restarts goes on with its map
      LFG_MAPPING_STATE_PATH: /state/mapping-episode.npz
    volumes: ["mapping-state:/state"]
    ports: ["8103:8103"]

  planner: &planner
    <<: *service
    profiles: ["sim"]
    command: ["python", "-m", "services.planner"]
    environment: &planner-env
      <<: *env
      LFG_PLANNER_HTTP_PORT: "8105"
      LFG_PLANNER_POLICY: ${LFG_PLANNER_POLICY:-lfg}
      # hybrid: embedding scores on the robot at once (no network), the LLM's replace them when they come
      LFG_PLANNER_LOCAL_EMBEDDING: ${LFG_PLANNER_LOCAL_EMBEDDING:-false}
      LFG_PLANNER_LLM_WEIGHT: ${LFG_PLANNER_LLM_WEIGHT:-1.0}
    ports: ["8105:8105"]

  llm:
    <<: *service
    profiles: ["sim", "laptop"]
    command: ["python", "-m", "services.llm"]
    environment:
      <<: *env
      LFG_LLM_HTTP_PORT: "8104"
      LFG_LLM_VARIANT: ${LFG_LLM_VARIANT:-lfg}
      LFG_LLM_BACKEND: ${LFG_LLM_BACKEND:-embedded}
      LFG_LLM_BASE_URL: ${LFG_LLM_BASE_URL:-}
      LFG_LLM_MODEL: ${LFG_LLM_MODEL:-}
      LFG_LLM_API_KEY: ${LFG_LLM_API_KEY:-}
      LFG_LLM_ROBOTS: ${LFG_LLM_ROBOTS:-}
      LFG_LLM_CACHE_PATH: /cache/llm-cache.sqlite
    volumes: ["llm-cache:/cache"]
    ports: ["8104:8104"]

  # the live page that shows what a robot thinks (docs/console.md), where a person watches from
  console:
    <<: *service
    profiles: ["sim", "laptop"]
    command: ["python", "-m", "services.console"]
    environment:
      <<: *env
      LFG_CONSOLE_HTTP_PORT: "8100"
      LFG_CONSOLE_ROBOTS: ${LFG_CONSOLE_ROBOTS:-*}
    ports: ["8100:8100"]

  # the robot profile: the robot's own drivers (camera, odometry, base) reach the bus through
  # zenoh-bridge-ros2dds, services/ros2 turns their topics into frames and actions into cmd_vel, and every
  # service logs in to the robot's router as its own user (docs/robot.md)
  ros2dds:
    # not run here (no Docker engine on the project's machines): the tag follows the router's Zenoh version
    image: ${LFG_ROS2DDS_IMAGE:-eclipse/zenoh-bridge-ros2dds:1.10.2}
    profiles: ["robot"]
    restart: unless-stopped
    network_mode: host  # DDS discovery needs the robot's own network; it reaches the router on 127.0.0.1:7447
    command: ["-c", "/run/secrets/ros2dds.json5"]
    environment: { ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-0}" }
    secrets: [{ source: ros2dds-config, target: ros2dds.json5 }]

  ros2:
    <<: *service
    profiles: ["robot"]
    command: ["python", "-m", "services.ros2"]
    environment:
      <<: *env
      LFG_ROS2_HTTP_PORT: "8106"
      LFG_ZENOH_USER: ros2
      LFG_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-password
      # your robot's topics and distribution (docs/robot.md, "Settings")
      LFG_ROS2_DISTRO: ${LFG_ROS2_DISTRO:-jazzy}
      LFG_ROS2_RGB_TOPIC: ${LFG_ROS2_RGB_TOPIC:-/camera/color/image_raw}
      LFG_ROS2_DEPTH_TOPIC: ${LFG_ROS2_DEPTH_TOPIC:-/camera/depth/image_rect_raw}
      LFG_ROS2_CAMERA_INFO_TOPIC: ${LFG_ROS2_CAMERA_INFO_TOPIC:-/camera/color/camera_info}
      LFG_ROS2_ODOM_TOPIC: ${LFG_ROS2_ODOM_TOPIC:-/odom}
      LFG_ROS2_CMD_VEL_TOPIC: ${LFG_ROS2_CMD_VEL_TOPIC:-/cmd_vel}
      LFG_ROS2_CAMERA_HEIGHT_M: ${LFG_ROS2_CAMERA_HEIGHT_M:-0.88}
      LFG_ROS2_MAX_LINEAR_MPS: ${LFG_ROS2_MAX_LINEAR_MPS:-0.25}
      LFG_ROS2_MAX_ANGULAR_RPS: ${LFG_ROS2_MAX_ANGULAR_RPS:-0.6}
      LFG_ROS2_OUTPUT: ${LFG_ROS2_OUTPUT:-actions}
    secrets: [{ source: ros2-password, target: zenoh-password }]
    ports: ["8106:8106"]

  perception-robot:
    <<: *perception
    profiles: ["robot"]
    environment: { <<: *perception-env, LFG_ZENOH_USER: perception,
                   LFG_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-password }
    secrets: [{ source: perception-password, target: zenoh-password }]

  mapping-robot:
    <<: *mapping
    profiles: ["robot"]
    environment: { <<: *mapping-env, LFG_ZENOH_USER: mapping,
                   LFG_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-password }
    secrets: [{ source: mapping-password, target: zenoh-password }]

  planner-robot:
    <<: *planner
    profiles: ["robot"]
    environment: { <<: *planner-env, LFG_ZENOH_USER: planner,
                   LFG_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-password }
    secrets: [{ source: planner-password, target: zenoh-password }]

volumes:
  llm-cache: {}
  sim-state: {}
  mapping-state: {}

# made by deploy/make-secrets.sh, never committed (deploy/secrets/ is ignored)
secrets:
  zenoh-users: { file: ./deploy/secrets/zenoh-users.txt }
  ca: { file: ./deploy/secrets/ca.pem }
  robot-key: { file: ./deploy/secrets/robot-key.pem }
  robot-cert: { file: ./deploy/secrets/robot-cert.pem }
  laptop-key: { file: ./deploy/secrets/laptop-key.pem }
  laptop-cert: { file: ./deploy/secrets/laptop-cert.pem }
  ros2-password: { file: ./deploy/secrets/ros2-password }
  ros2dds-config: { file: ./deploy/secrets/ros2dds.json5 }
  perception-password: { file: ./deploy/secrets/perception-password }
  mapping-password: { file: ./deploy/secrets/mapping-password }
  planner-password: { file: ./deploy/secrets/planner-password }
