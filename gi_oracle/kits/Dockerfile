# PrairieLearn's grading image for a gi-oracle question: Python and THIS kit's gi-oracle.
#   docker build --platform linux/amd64 -t @IMAGE@ . && docker push @IMAGE@
# (PrairieLearn pulls the image named in the question's info.json; grading runs without network.)
FROM python:3.12-slim
COPY @WHEEL@ /tmp/
# gi-oracle and its dependencies in a venv root alone reads; the student's code (an unprivileged user where
# bubblewrap cannot start) gets the standard library and a NumPy of its own, readable by every user
RUN python -m venv /opt/gi-oracle && chmod 700 /opt/gi-oracle \
 && /opt/gi-oracle/bin/python -m pip install --no-cache-dir /tmp/@WHEEL@ && rm /tmp/@WHEEL@ \
 && /opt/gi-oracle/bin/python -m pip install --no-cache-dir --no-deps --target /opt/student-numpy \
      "numpy==$(/opt/gi-oracle/bin/python -c 'import numpy; print(numpy.__version__)')" \
 && chmod -R a+rX /opt/student-numpy && /opt/gi-oracle/bin/gi-oracle --version
ENV PATH=/opt/gi-oracle/bin:$PATH GI_ORACLE_STUDENT_NUMPY=/opt/student-numpy
