# Ray cluster launcher (AWS EC2): a CPU head and autoscaling GPU workers, all in the dasp image.
#
#   pip install "ray[default]==2.61.0" boto3      # on your laptop; AWS credentials for EC2 there
#   ray up infra/aws/cluster.yaml                  # start (or update) the cluster
#   ray dashboard infra/aws/cluster.yaml           # forwards the dashboard to localhost:8265
#   dasp submit train --address http://127.0.0.1:8265 --config jobs/configs/train.yaml ...
#   ray down infra/aws/cluster.yaml
#
# S3 access comes from the IAM instance profile `dasp-ray-node` (every node): it needs
# s3:GetObject/PutObject/ListBucket/DeleteObject on the data and runs buckets, plus the
# permissions Ray's autoscaler needs on the head (ec2:RunInstances, ec2:TerminateInstances,
# ec2:Describe*, iam:PassRole for the worker profile). No key is written to any node.
# MLflow credentials: store them in AWS Secrets Manager (secret `dasp/mlflow-client`, JSON
# {"username": ..., "password": ...}); initialization_commands below write them into the
# node's environment file, readable only by its owner, never into this file.
#
# Image: infra/docker/Dockerfile tagged dasp:0.1.0 and pushed to your ECR repository; set
# the registry below (111122223333.dkr.ecr.us-east-1.amazonaws.com is a placeholder).
cluster_name: dasp

max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-east-1
  availability_zone: us-east-1a,us-east-1b
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

docker:
  image: 111122223333.dkr.ecr.us-east-1.amazonaws.com/dasp:0.1.0
  container_name: dasp
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    - --shm-size=16g
    - --env MLFLOW_TRACKING_URI=http://mlflow.internal.example:5000
    - --env-file /home/ubuntu/.dasp-mlflow.env

head_node_type: head

available_node_types:
  head:
    # CPU only: GCS, dashboard / Jobs API, job drivers. It schedules no training.
    resources: {CPU: 0}
    node_config:
      InstanceType: m6i.2xlarge
      ImageId: ami-0123456789abcdef0  # a Deep Learning Base AMI (NVIDIA driver + docker) of your region
      IamInstanceProfile:
        Name: dasp-ray-node
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200, VolumeType: gp3}
  gpu:
    min_workers: 0
    max_workers: 8
    resources: {CPU: 8, GPU: 1}
    node_config:
      InstanceType: g5.2xlarge
      ImageId: ami-0123456789abcdef0
      IamInstanceProfile:
        Name: dasp-ray-node
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200, VolumeType: gp3}
      InstanceMarketOptions:
        MarketType: spot  # train with train.max_failures>0: a reclaimed node resumes from the last checkpoint

# Outside the container, before docker starts: log in to ECR with the instance profile, and
# write the MLflow client credentials (from Secrets Manager) to a root-owned env file.
initialization_commands:
  - aws ecr get-login-password --region us-east-1 | docker login --username AWS --password-stdin 111122223333.dkr.ecr.us-east-1.amazonaws.com
  - >-
    aws secretsmanager get-secret-value --region us-east-1 --secret-id dasp/mlflow-client
    --query SecretString --output text
    | python3 -c 'import json,sys; d=json.load(sys.stdin); print("MLFLOW_TRACKING_USERNAME=" + d["username"]); print("MLFLOW_TRACKING_PASSWORD=" + d["password"])'
    > /home/ubuntu/.dasp-mlflow.env && chmod 600 /home/ubuntu/.dasp-mlflow.env

# The image has everything installed.
setup_commands: []
head_setup_commands: []
worker_setup_commands: []

head_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --head --port=6379 --object-manager-port=8076 --autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=0.0.0.0

worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
