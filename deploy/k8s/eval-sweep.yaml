# A carotid evaluation sweep as a Kubernetes Indexed Job: completion index I runs
# `eval --shard I/N` and writes /results/shard-I on a shared volume; the merge Job (below, run once
# this one has completed) puts them together into /results/carotid.json and carotid.md.
#   kubectl apply -f deploy/k8s/eval-sweep.yaml   # after pushing the image and creating the volume
# Change `completions` and the N in `--shard` together, and the merge's shard list with them.
apiVersion: batch/v1
kind: Job
metadata:
  name: sonodojo-eval
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: sonodojo-headless:latest
          command: ["/bin/sh", "-c"]
          args:
            - >-
              sonodojo-headless eval --task carotid --methods ultradp,vs,bc --trials 100
              --quiet --shard "$JOB_COMPLETION_INDEX/4" --out "/results/shard-$JOB_COMPLETION_INDEX"
          resources:
            requests: {cpu: "1", memory: 2Gi}
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: sonodojo-results}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: sonodojo-merge
spec:
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: sonodojo-headless:latest
          args: ["merge", "/results/shard-0", "/results/shard-1", "/results/shard-2",
                 "/results/shard-3", "--out", "/results"]
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: sonodojo-results}
