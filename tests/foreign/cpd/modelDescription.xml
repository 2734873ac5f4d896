<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="cpd" guid="{8f3c2a6e-5b1d-4c7e-9a0f-cpd000000001}"
  description="PD joint control, tau = Kp (qd - q) + Kv (dqd - dq), hand-written C (Reference-FMUs style)"
  generationTool="hand-written" variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="cpd" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true" canNotUseMemoryManagementFunctions="true">
    <SourceFiles>
      <File name="model.c"/>
      <File name="fmi2Functions.c"/>
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="N.m.s/rad"><BaseUnit kg="1" m="2" s="-1" rad="-1"/></Unit>
    <Unit name="N.m/rad"><BaseUnit kg="1" m="2" s="-2" rad="-1"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/></Unit>
    <Unit name="rad/s"><BaseUnit s="-1" rad="1"/></Unit>
    <Unit name="rad/s2"><BaseUnit s="-2" rad="1"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="refused calls"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="6.28" stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="Kp[1]" valueReference="0" description="proportional gain of joint 1" causality="parameter" variability="tunable"><Real start="200" unit="N.m/rad"/></ScalarVariable>
    <ScalarVariable name="Kp[2]" valueReference="1" description="proportional gain of joint 2" causality="parameter" variability="tunable"><Real start="200" unit="N.m/rad"/></ScalarVariable>
    <ScalarVariable name="Kv[1]" valueReference="2" description="derivative gain of joint 1" causality="parameter" variability="tunable"><Real start="10" unit="N.m.s/rad"/></ScalarVariable>
    <ScalarVariable name="Kv[2]" valueReference="3" description="derivative gain of joint 2" causality="parameter" variability="tunable"><Real start="10" unit="N.m.s/rad"/></ScalarVariable>
    <ScalarVariable name="qd[1]" valueReference="4" description="desired angle of joint 1" causality="input"><Real start="0" unit="rad"/></ScalarVariable>
    <ScalarVariable name="qd[2]" valueReference="5" description="desired angle of joint 2" causality="input"><Real start="0" unit="rad"/></ScalarVariable>
    <ScalarVariable name="dqd[1]" valueReference="6" description="desired velocity of joint 1" causality="input"><Real start="0" unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="dqd[2]" valueReference="7" description="desired velocity of joint 2" causality="input"><Real start="0" unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="ddqd[1]" valueReference="8" description="desired acceleration of joint 1 (unused)" causality="input"><Real start="0" unit="rad/s2"/></ScalarVariable>
    <ScalarVariable name="ddqd[2]" valueReference="9" description="desired acceleration of joint 2 (unused)" causality="input"><Real start="0" unit="rad/s2"/></ScalarVariable>
    <ScalarVariable name="q[1]" valueReference="10" description="measured angle of joint 1" causality="input"><Real start="0" unit="rad"/></ScalarVariable>
    <ScalarVariable name="q[2]" valueReference="11" description="measured angle of joint 2" causality="input"><Real start="0" unit="rad"/></ScalarVariable>
    <ScalarVariable name="dq[1]" valueReference="12" description="measured velocity of joint 1" causality="input"><Real start="0" unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="dq[2]" valueReference="13" description="measured velocity of joint 2" causality="input"><Real start="0" unit="rad/s"/></ScalarVariable>
    <ScalarVariable name="tau[1]" valueReference="14" description="torque command for joint 1" causality="output" initial="calculated"><Real unit="N.m"/></ScalarVariable>
    <ScalarVariable name="tau[2]" valueReference="15" description="torque command for joint 2" causality="output" initial="calculated"><Real unit="N.m"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="15" dependencies="5 7 11 13"/>
      <Unknown index="16" dependencies="6 8 12 14"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="15" dependencies="1 3 5 7 11 13"/>
      <Unknown index="16" dependencies="2 4 6 8 12 14"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
