# A standing Ray cluster for dasp: a CPU head (GCS, dashboard, Jobs API) and an autoscaling
# GPU worker group (0..8 pods, one GPU each), plus a small CPU group for data jobs.
#
#   kubectl apply -f infra/kuberay/serviceaccount.yaml -f infra/kuberay/raycluster.yaml
#   kubectl port-forward svc/dasp-head-svc 8265:8265
#   dasp submit train --address http://127.0.0.1:8265 --config jobs/configs/...yaml
#
# Image: infra/docker/Dockerfile, tag dasp:0.1.0 (push it to your registry and change
# `image:` below; see infra/kuberay/README.md).
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: dasp
  labels:
    app.kubernetes.io/part-of: dasp
spec:
  rayVersion: "2.61.0"
  # The Ray autoscaler adds and removes worker pods as jobs ask for GPUs.
  enableInTreeAutoscaling: true
  autoscalerOptions:
    upscalingMode: Default
    idleTimeoutSeconds: 300
  headGroupSpec:
    serviceType: ClusterIP
    rayStartParams:
      # The head runs the GCS, the dashboard / Jobs API and job drivers only; no training.
      num-cpus: "0"
      dashboard-host: "0.0.0.0"
    template:
      metadata:
        labels:
          app.kubernetes.io/part-of: dasp
      spec:
        serviceAccountName: dasp-ray
        containers:
          - name: ray-head
            image: dasp:0.1.0
            ports:
              - {containerPort: 6379, name: gcs-server}
              - {containerPort: 8265, name: dashboard}
              - {containerPort: 10001, name: client}
            resources:
              requests: {cpu: "4", memory: 16Gi}
              limits: {cpu: "4", memory: 16Gi}
            env: &dasp-env
              - name: MLFLOW_TRACKING_URI
                value: http://mlflow.mlflow.svc.cluster.local:5000
              # MLflow basic-auth user of the jobs, from a Secret (secrets.example.yaml).
              - name: MLFLOW_TRACKING_USERNAME
                valueFrom: {secretKeyRef: {name: dasp-mlflow-client, key: username, optional: true}}
              - name: MLFLOW_TRACKING_PASSWORD
                valueFrom: {secretKeyRef: {name: dasp-mlflow-client, key: password, optional: true}}
              - name: AWS_REGION
                value: us-east-1
            # Static S3 keys only where IRSA is not available (the Secret may not exist).
            envFrom: &dasp-envfrom
              - secretRef: {name: dasp-s3, optional: true}
  workerGroupSpecs:
    - groupName: gpu
      replicas: 0
      minReplicas: 0
      maxReplicas: 8
      rayStartParams: {}
      template:
        metadata:
          labels:
            app.kubernetes.io/part-of: dasp
        spec:
          serviceAccountName: dasp-ray
          tolerations:
            - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
          containers:
            - name: ray-worker
              image: dasp:0.1.0
              resources:
                requests: {cpu: "8", memory: 48Gi, nvidia.com/gpu: "1"}
                limits: {cpu: "8", memory: 48Gi, nvidia.com/gpu: "1"}
              env: *dasp-env
              envFrom: *dasp-envfrom
              volumeMounts:
                - {name: dshm, mountPath: /dev/shm}
          volumes:
            # DataLoader workers and NCCL need more shared memory than the 64 MiB default.
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 16Gi}
    - groupName: cpu
      # Data generation, sharding and Tune's trial drivers.
      replicas: 0
      minReplicas: 0
      maxReplicas: 4
      rayStartParams: {}
      template:
        metadata:
          labels:
            app.kubernetes.io/part-of: dasp
        spec:
          serviceAccountName: dasp-ray
          containers:
            - name: ray-worker
              image: dasp:0.1.0
              resources:
                requests: {cpu: "8", memory: 32Gi}
                limits: {cpu: "8", memory: 32Gi}
              env: *dasp-env
              envFrom: *dasp-envfrom
