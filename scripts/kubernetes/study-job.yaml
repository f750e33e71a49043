# One shard of an `fmsched study` per completion index of a Kubernetes
# Indexed Job (docs/study.md). Set `completions` and `parallelism`, and
# FMSCHED_SHARDS to the same number as `completions`: pod I runs
#   fmsched study SPEC --out /study/shard-I --shard auto
# (the shard is JOB_COMPLETION_INDEX of FMSCHED_SHARDS). The image must hold
# the fmsched binary (built with the default features) and the repository's
# examples/ (the specs name lines and policies relative to themselves); the
# volume `study` is shared by the pods and the merge, e.g. a ReadWriteMany
# PersistentVolumeClaim. A pod that is restarted skips the runs it finished
# and resumes a training stopped halfway. When the Job has completed:
#   kubectl apply -f scripts/kubernetes/study-merge.yaml   (or run by hand:)
#   fmsched study merge /study/shard-* --out /study/merged
apiVersion: batch/v1
kind: Job
metadata:
  name: fmsched-study
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: study
          image: fmsched:latest          # your image with /usr/local/bin/fmsched and /fmsched/examples
          workingDir: /fmsched
          command: ["sh", "-c"]
          args:
            - exec fmsched study "$SPEC" --out "/study/shard-$JOB_COMPLETION_INDEX" --shard auto --threads 2
          env:
            - name: SPEC
              value: examples/studies/fig6.yaml
            - name: FMSCHED_SHARDS       # = completions
              value: "8"
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: study, mountPath: /study}
      volumes:
        - name: study
          persistentVolumeClaim:
            claimName: fmsched-study
