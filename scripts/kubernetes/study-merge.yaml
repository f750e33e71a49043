# Gather the shards of scripts/kubernetes/study-job.yaml once that Job has
# completed: fmsched study merge /study/shard-* --out /study/merged
apiVersion: batch/v1
kind: Job
metadata:
  name: fmsched-study-merge
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: fmsched:latest
          command: ["sh", "-c"]
          args:
            - exec fmsched study merge /study/shard-* --out /study/merged
          volumeMounts:
            - {name: study, mountPath: /study}
      volumes:
        - name: study
          persistentVolumeClaim:
            claimName: fmsched-study
