<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="lagged_point" guid="{4c1f7a92-3e5b-4d08-9a6e-7b2d5c8e1f34}"
  description="Point mass behind a first-order acceleration lag, with its own names for everything"
  generationTool="quadrotor-hybrid plant_fmu (hand-written C, a test fixture)" variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="lagged_point" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true"
    providesDirectionalDerivative="false" canInterpolateInputs="false" maxOutputDerivativeOrder="0">
    <SourceFiles>
      <File name="fmi2_cs.c"/>
      <File name="model.c"/>
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Calls that failed, and why"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.005"/>
  <ModelVariables>
    <!-- 1 -->
    <ScalarVariable name="acc_x" valueReference="0" description="Commanded acceleration, x" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 2 -->
    <ScalarVariable name="acc_y" valueReference="1" description="Commanded acceleration, y" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 3 -->
    <ScalarVariable name="acc_z" valueReference="2" description="Commanded acceleration, z" causality="input" variability="continuous">
      <Real unit="m/s2" start="0"/>
    </ScalarVariable>
    <!-- 4 -->
    <ScalarVariable name="pos_x" valueReference="3" description="Position, x" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 5 -->
    <ScalarVariable name="pos_y" valueReference="4" description="Position, y" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 6 -->
    <ScalarVariable name="pos_z" valueReference="5" description="Position, z" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 7 -->
    <ScalarVariable name="vel_x" valueReference="6" description="Velocity, x" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 8 -->
    <ScalarVariable name="vel_y" valueReference="7" description="Velocity, y" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 9 -->
    <ScalarVariable name="vel_z" valueReference="8" description="Velocity, z" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 10 -->
    <ScalarVariable name="tau" valueReference="9" description="Time constant of the acceleration lag" causality="parameter" variability="fixed" initial="exact">
      <Real unit="s" start="0.05"/>
    </ScalarVariable>
    <!-- 11 -->
    <ScalarVariable name="start_x" valueReference="10" description="Initial position, x" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="-1.0"/>
    </ScalarVariable>
    <!-- 12 -->
    <ScalarVariable name="start_y" valueReference="11" description="Initial position, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="2.0"/>
    </ScalarVariable>
    <!-- 13 -->
    <ScalarVariable name="start_z" valueReference="12" description="Initial position, z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m" start="0.5"/>
    </ScalarVariable>
    <!-- 14 -->
    <ScalarVariable name="start_vx" valueReference="13" description="Initial velocity, x" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 15 -->
    <ScalarVariable name="start_vy" valueReference="14" description="Initial velocity, y" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 16 -->
    <ScalarVariable name="start_vz" valueReference="15" description="Initial velocity, z" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
