# kubectl apply -k deploy/k8s   (after creating the caadrl-token secret; see deploy/README.md)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - namespace.yaml
  - config.yaml
  - learner.yaml
  - actors.yaml
images:
  - name: caadrl
    newName: caadrl
    newTag: latest
