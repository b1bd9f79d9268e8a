"""Keywords: deploy a model, check which one serves a robot."""

from __future__ import annotations

from robot.api import logger
from robot.api.deco import keyword

from .context import Component


class ModelKeywords(Component):
    @keyword("Deploy Model")
    def deploy_model(self, model_id: str | None = None, robot_id: str = "arm0") -> dict:
        """Deploys a model for ``robot_id`` (`POST /models/{model_id}/deploy`); returns the answer.

        ``model_id`` defaults to the model this run trained. From then on the model serves
        `/infer` and the loop.
        """
        model_id = model_id or self._trained_model_id()
        with self._gateway.errors():
            answer = self._api.deploy(model_id, robot_id)
        self._run.deployed_model = model_id
        logger.info(f"model {model_id} deployed for {robot_id}")
        return answer.body

    @keyword("Deployed Model Should Be")
    def deployed_model_should_be(self, model_id: str | None = None, robot_id: str = "arm0") -> None:
        """Fails unless `GET /models` says ``model_id`` serves ``robot_id``."""
        model_id = model_id or self._trained_model_id()
        with self._gateway.errors():
            deployed = self._api.models().deployed.get(robot_id)
        if deployed != model_id:
            raise AssertionError(
                f"deployed model for {robot_id} should be {model_id}, is {deployed}"
            )

    def _trained_model_id(self) -> str:
        job = self._run.job or {}
        if job.get("status") != "succeeded" or not job.get("model_id"):
            raise AssertionError("no model was trained in this run (see the training task)")
        return job["model_id"]
