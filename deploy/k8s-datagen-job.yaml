# Render a SPADE dataset as a Kubernetes Indexed Job: one shard per completion index, all
# writing into one shared volume; then run `spade-datagen merge /data` once (e.g. kubectl exec or
# a follow-up Job). The image needs spade-datagen and Blender (scripts/bootstrap.sh full).
apiVersion: batch/v1
kind: Job
metadata:
  name: spade-datagen
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimit: 32
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: render
          image: spade:latest
          # JOB_COMPLETION_INDEX is set by Kubernetes; --shard 16 takes the index from it.
          command: ["spade-datagen", "render", "--out", "/data", "--shard", "16",
                    "--sequences", "250", "--frames", "60", "--res", "512", "--samples", "16", "--flow"]
          resources:
            requests: { cpu: "4", memory: 8Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: spade-data }
