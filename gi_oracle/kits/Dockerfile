# PrairieLearn's grading image for a gi-oracle question: Python and THIS kit's gi-oracle.
#   docker build --platform linux/amd64 -t @IMAGE@ . && docker push @IMAGE@
# (PrairieLearn pulls the image named in the question's info.json; grading runs without network.)
FROM python:3.12-slim
COPY @WHEEL@ /tmp/
RUN python -m pip install --no-cache-dir /tmp/@WHEEL@ && rm /tmp/@WHEEL@ && gi-oracle --version
