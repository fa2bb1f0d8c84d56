# The teacher checkpoint is read from a local path on every node (pipeline/teacher/job.py), so it
# comes from the ReadOnlyMany claim `dasp-teacher` mounted at /home/ray/teacher.
# RayJob: The teacher job on Ray Data: day windows -> GPU actor pool -> prior shards on S3.
# KubeRay creates a cluster from rayClusterSpec, submits the entrypoint through the Jobs API,
# and deletes the cluster when the job ends (shutdownAfterJobFinishes).
#
#   kubectl apply -f infra/kuberay/serviceaccount.yaml -f infra/kuberay/rayjob-teacher.yaml
#   kubectl get rayjob dasp-teacher -w
#   kubectl logs -f job/dasp-teacher          # the submitter: the job's logs
#
# The entrypoint runs the code baked into the image (dasp:0.1.0, WORKDIR /home/ray/dasp).
# To run edited code without rebuilding, use `dasp submit teacher` against a standing
# RayCluster instead (infra/kuberay/README.md). Bucket names below are examples: edit them.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: dasp-teacher
  labels:
    app.kubernetes.io/part-of: dasp
    dasp.io/job-kind: teacher
spec:
  entrypoint: >-
    python jobs/teacher.py --config jobs/configs/teacher.yaml windows_url=s3://dasp-data/robotcar/windows out_url=s3://dasp-data/robotcar/priors checkpoint=/home/ray/teacher/checkpoint.pt concurrency=4 num_gpus_per_actor=1 tracking.tracking_uri=http://mlflow.mlflow.svc.cluster.local:5000
  runtimeEnvYAML: |
    working_dir: /home/ray/dasp
  submissionMode: K8sJobMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  activeDeadlineSeconds: 43200
  backoffLimit: 0
  submitterPodTemplate:
    spec:
      restartPolicy: Never
      serviceAccountName: dasp-ray
      containers:
        - name: ray-job-submitter
          image: dasp:0.1.0
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {cpu: "1", memory: 1Gi}
  rayClusterSpec:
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
              volumeMounts:
                - {name: teacher, mountPath: /home/ray/teacher, readOnly: true}
          volumes:
            # The day-stage checkpoint, read by the driver (its hash) and by every actor: a
            # ReadOnlyMany claim (EFS, FSx, NFS) holding checkpoint.pt or Monodepth2 files.
            - name: teacher
              persistentVolumeClaim: {claimName: dasp-teacher, readOnly: true}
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
                  - {name: teacher, mountPath: /home/ray/teacher, readOnly: true}
            volumes:
              # DataLoader workers and NCCL need more shared memory than the 64 MiB default.
              - name: dshm
                emptyDir: {medium: Memory, sizeLimit: 16Gi}
              - name: teacher
                persistentVolumeClaim: {claimName: dasp-teacher, readOnly: true}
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
